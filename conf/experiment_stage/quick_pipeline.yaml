# @package _global_
# experiment=quick for pipeline=dugm_r: the whole chain in about 8 minutes on 2 cores (measured in
# docs/recovery.md). It checks the chain end to end; its policies are far from the committed ones.
pipeline:
  stages:
    nominal:                      # as experiment=quick for stage=nominal, with 8x the frames: at 61,440 the
      num_envs: 32                # policy never reaches a goal, and the RVF then sees almost no collisions
      frames_per_batch: 2048
      total_frames: 491_520       # 240 updates, 8 minutes measured
      eval: {every: 15, episodes: 16, max_steps: 300}
      checkpoint: {every: 5}
    rvf_collect:
      episodes: 256
      episodes_per_shard: 128
      num_envs: 32
    rvf_train:
      max_epochs: 4
      patience: 2
    calibrate:
      fallback: closest           # an RVF trained for seconds rarely meets the paper's constraints: use the
                                  # closest candidate and record feasible: false (never silent)
    recovery:
      num_envs: 32
      frames_per_batch: 512
      total_frames: 8192          # 16 updates
      max_env_steps_per_batch: 60_000
      ppo: {minibatch_size: 128, epochs: 2}
      eval: {every: 3, episodes: 16, max_steps: 300}
  evaluate:
    benchmark_overrides:
      procedural: {episodes: 16}
