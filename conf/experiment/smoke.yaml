# @package _global_
# Seconds: the tests' smoke preset (tiny batch, two updates, a 4-task validation set).
defaults:
  - override /stage: nominal

env:
  max_steps: 40
stage:
  num_envs: 4
  frames_per_batch: 64
  total_frames: 128
  num_threads: 1
  ppo:
    epochs: 1
    minibatch_size: 32
  eval:
    every: 1
    episodes: 4
    max_steps: 20
  checkpoint:
    every: 1
  log:
    curve_every: 1
  progress: false
