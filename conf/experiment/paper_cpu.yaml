# @package _global_
# The full local budget: about 2 hours on 2 cores (docs/training.md). Resumable: resume=<run_dir>.
# dugmr stage=nominal observation=dugm experiment=paper_cpu seed=0
defaults:
  - override /stage: nominal

stage:
  total_frames: 5_000_000
  eval:
    every: 40
    episodes: 64
  checkpoint:
    every: 10
