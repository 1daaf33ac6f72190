# @package _global_
# DUGM-R end to end in one run directory (paper, Fig. 1): nominal PPO -> RVF dataset -> RVF -> thresholds ->
# recovery PPO -> evaluation of the nominal policy alone and of DUGM-R (src/dugmr/stages/pipeline.py).
#   dugmr pipeline=dugm_r observation=dugm run_dir=runs/dugm_r                  # the paper's budgets
#   dugmr pipeline=dugm_r experiment=quick                                      # ~8 minutes on 2 cores
#   dugmr pipeline=dugm_r pipeline.stages.recovery.total_frames=200000 ...     # any stage field
# The same command with the same run_dir continues an interrupted pipeline.
defaults:
  - /stage@pipeline.stages.nominal: nominal
  - /stage@pipeline.stages.rvf_collect: rvf_collect
  - /stage@pipeline.stages.rvf_train: rvf_train
  - /stage@pipeline.stages.calibrate: calibrate
  - /stage@pipeline.stages.recovery: recovery
  - override /stage: pipeline

pipeline:
  name: dugm_r
  order: [nominal, rvf_collect, rvf_train, calibrate, recovery, evaluate]
  evaluate:                       # after the stages: each controller on each benchmark (stage=evaluate)
    benchmarks: [procedural]      # add clinical for the held-out benchmark (90 episodes)
    controllers: [policy, dugm_r] # the nominal policy alone and DUGM-R (run_dir's artifacts)
    benchmark_overrides: {}       # per benchmark, fields merged into its node (e.g. procedural: {episodes: 16})
