# @package _global_
# About a minute on 2 cores (65 s measured): checks the stage end to end, not a trained policy.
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
