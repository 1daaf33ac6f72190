# @package _global_
# About 5 minutes on 2 cores: checks the pipeline end to end, not a trained policy.
# dugmr stage=nominal experiment=quick
stage:
  num_envs: 32
  frames_per_batch: 2048
  total_frames: 61_440        # 30 updates
  eval:
    every: 15
    episodes: 16
    max_steps: 300
  checkpoint:
    every: 5
