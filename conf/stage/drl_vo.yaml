# DRL-VO (Xie and Dames, IEEE T-RO 2023) as a learned baseline: its observation, networks and reward, trained
# with PPO on our training distribution (stages/drl_vo.py, docs/controllers.md "DRL-VO").
#   dugmr stage=drl_vo                     # observation=drl_vo and model=drl_vo come with it
#   dugmr stage=drl_vo experiment=quick    # a few updates with a narrow network: checks the stage, not a policy
#   dugmr stage=evaluate controller=policy controller.checkpoint=<run_dir>/drl_vo.pt controller.label=drl_vo
# Sources: "released" = TempleRAIL/drl_vo_nav (drl_vo_train.py: SB3 PPO kwargs; drl_nav_env.py: reward);
# "SB3" = the Stable-Baselines3 PPO default the released training left in place; "ours" = our choice.
defaults:
  - override /observation@_global_.observation: drl_vo
  - override /model@_global_.model: drl_vo

name: drl_vo
_target_: dugmr.stages.drl_vo.run
num_envs: 8                   # ours: environments stepped together (released: one Gazebo env)
frames_per_batch: 512         # released n_steps = 512 (x 1 env): 8 envs x 64 steps here
total_frames: 2_000_000       # released total_timesteps = 2e6
num_threads: auto             # torch/numba threads: auto (dugmr/threads.py) or an integer >= 1
collector:
  kind: single                # single: Collector over the batched env; multi_sync: MultiSyncCollector
  workers: 2                  # multi_sync only
  exclude_keys: [scan, tracks, truth, final_goal]   # dropped after the reward transform has read them
ppo:
  lr: 1.0e-3                  # released learning_rate of the training from scratch (5e-5: its fine-tuning)
  anneal_lr: false            # SB3: constant learning rate
  gamma: 0.99                 # SB3
  lmbda: 0.95                 # SB3 gae_lambda
  clip_epsilon: 0.2           # SB3 clip_range
  entropy_coef: 0.0           # SB3 ent_coef
  critic_coef: 0.5            # SB3 vf_coef
  loss_critic_type: l2        # SB3: MSE of the value
  clip_value: null            # SB3 clip_range_vf = None
  epochs: 10                  # released n_epochs
  minibatch_size: 128         # released batch_size
  max_grad_norm: 0.5          # SB3, one norm over all parameters (the shared extractor: one group)
  normalize_advantage: true   # SB3
  reward_scale: 1.0           # SB3: no reward scaling
  adam_eps: 1.0e-5            # SB3 (torch Adam eps 1e-5 in SB3's policy optimizer)
reward:                       # rewards.py:DRLVORewardConfig; released drl_nav_env.py:_compute_reward
  arrival: 20.0               # r_arrival (and -r_arrival at the iteration limit)
  waypoint: 3.2               # r_waypoint
  progress_lag: 10            # DIST_NUM: the distance to the goal is compared with the one 10 steps earlier
  collision: -20.0            # r_collision
  obstacle: -0.2              # r_scan
  obstacle_range: 0.9         # m, d_m = 3 x the released robot's 0.3 m radius (kept in metres)
  angle: 0.6                  # r_angle
  angle_threshold: 0.5235987755982988   # theta_m = pi / 6
  rotation: -0.1              # r_rotation
  rotation_threshold: 1.0     # w_m, rad/s
  vo_range: 7.0               # m, pedestrians considered by the velocity obstacles
  vo_radius: 0.9              # m, collision cone radius = 3 x 0.3 m (kept in metres)
  vo_headings: 60             # candidate headings (released: 60 random; ours: 60 evenly spaced)
  vo_blocked_heading: 1.5707963267948966   # theta_d = pi / 2 when every candidate is blocked
eval:
  every: 20                   # updates between validation runs (also once at the end)
  episodes: 64                # fixed procedural validation tasks
  seed: ${validation_seed}
  max_steps: ${env.max_steps}
  final: true
checkpoint:
  every: 5                    # updates between atomic checkpoints (run_dir/checkpoints/latest.pt)
log:
  window: 200
  curve_every: 10
progress: true
init_from: null              # fine-tuning start (conf/stage/nominal.yaml)
