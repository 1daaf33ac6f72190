# Export the networks of a DUGM-R run to ONNX with a manifest (docs/deployment.md):
#   dugmr stage=export run_dir=runs/dugm_r                 # -> runs/dugm_r/onnx/
#   dugmr stage=export stage.checkpoint=checkpoints/dugm   # -> <run_dir>/onnx/
name: export
_target_: dugmr.stages.export.run
checkpoint: null        # the run directory to export (null: run_dir itself)
out: null               # the bundle directory (null: <run_dir>/onnx)
recovery: null          # null: the run's recovery.pt; "stop": the stop-on-risk ablation (no recovery network)
check_samples: 64       # inputs on which torch and onnxruntime are compared at export
