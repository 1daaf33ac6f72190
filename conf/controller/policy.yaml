# A learned policy from a checkpoint (e.g. the nominal stage's run_dir/nominal.pt), in its deterministic mode.
# The observation type is taken from the checkpoint; its observation and tracker settings from the
# config.yaml saved beside it (the run directory), else from this run's observation/perception config.
# dugmr stage=evaluate controller=policy controller.checkpoint=runs/nominal/<run>/nominal.pt
name: policy
_target_: dugmr.control.base.PolicyController
checkpoint: checkpoints/dugm/nominal.pt
label: null                   # the method name in reports; null = "policy (<observation>)"
