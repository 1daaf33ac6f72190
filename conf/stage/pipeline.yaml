# A chain of stages in one run directory (conf/pipeline/; dugmr pipeline=dugm_r). Set by the pipeline config.
name: pipeline
_target_: dugmr.stages.pipeline.run
skip_done: true     # a stage whose final artifact exists in run_dir is skipped (the others resume themselves)
