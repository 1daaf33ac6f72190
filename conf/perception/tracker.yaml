# LiDAR tracker (dugmr.perception.Tracker): every field of dugmr.perception.config.TrackerConfig, with its
# default, except num_beams, range_max and dt (perception.config.ENV_FIELDS): those are the env's
# (env.lidar.num_beams, env.lidar.range_max, env.dt), filled in when make_env builds the tracker. Each value is
# validated on load (a wrong name or range fails with the field's name); the docstrings in
# src/dugmr/perception/config.py and docs/tracking.md give the reason for each value (the noise values were
# tuned with scripts/eval_tracking.py). tests/test_perception_config.py keeps this file equal to the dataclass
# defaults. Build with dugmr.envs.make_tracker(env_cfg, OmegaConf.to_container(cfg.perception)).
max_tracks: 96
max_clusters: 64
backend: auto
# optional: track each scan on a second core while the simulator casts the next ones (same results; off by
# default; `python -m dugmr.speed.tracker_overhead 64` tells whether it pays here; see config.py)
overlap: false
clustering:
  lambda_deg: 20.0
  sigma_r: 0.02
  min_break: 0.1
  max_gap_beams: 1
  min_points: 3
  max_points: 200
  min_width: 0.05
  max_width: 0.75
  straight_abs: 0.03
  straight_rel: 0.12
  straight_min_width: 0.25
  radius_min: 0.15
  radius_max: 0.3
  fit_radius: 0.24
  fit_iters: 3
  split_min_width: 0.5
  split_max_width: 2.5
  split_prominence: 0.05
  split_window: 0.15
  split_reach: 0.35
  split_min_piece: 0.15
  split_part_width: 0.48
  split_round_ratio: 0.28
kalman:
  accel_std: 0.15
  manoeuvre_accel_std: 2.0
  manoeuvre_enter: 0.01
  manoeuvre_leave: 0.1
  turn_rate: 150.0
  turn_accel_std: 1.0
  turn_enter: 0.005
  turn_leave: 0.1
  meas_std: 0.015
  meas_std_per_m: 0.002
  init_pos_std: 0.0
  init_vel_std: 0.6
  centre_bias_std: 0.015
association:
  gate_chi2: 13.8
  gate_max_dist: 1.0
  hidden_gate_max_dist: 0.6
  method: greedy
  birth_hits: 2
  max_misses: 30
  report_max_misses: 9
  birth_min_dist: 0.35
  reacquire_dist: 0.5
  reacquire_keep_velocity: true
  stitch_growth: 0.2
  stitch_max_dist: 1.0
  stitch_max_dv: 0.6
  require_motion: true
  motion_grace: 3.0
  unproven_max_misses: 0
  moving_dist: 0.3
  moving_speed: 0.2
  moving_chi2: 13.8
static_map:
  enabled: true
  resolution: 0.2
  size: 64
  gap: 0.5
  persist: 1.0
  keep: 5.0
  fraction: 0.5
