env:
  dt: 0.1
  goal_tolerance: 0.25
  collision_distance: 0.19
  max_steps: 600
  world_file: null
  backend: auto
  world_pool: 64
  robot:
    radius: 0.089
    v_max: 0.22
    w_max: 2.84
    acc_v: 0.6
    acc_w: 7.5
  lidar:
    num_beams: 360
    range_min: 0.16
    range_max: 8.0
    noise_std:
    - 0.005
    - 0.02
    dropout:
    - 0.0
    - 0.03
  pedestrians:
    count:
    - 3
    - 5
    max_count: 5
    radius:
    - 0.2
    - 0.28
    speed:
    - 0.3
    - 0.9
    tau: 0.5
    agent_strength: 2.0
    agent_range: 0.3
    anisotropy: 0.35
    evasion: 0.4
    slide: 1.0
    robot_strength: 4.0
    robot_range: 0.6
    wall_strength: 4.0
    wall_range: 0.15
    max_speed_factor: 1.3
    waypoint_tolerance: 0.4
    wait_time:
    - 0.0
    - 2.0
    lateral_offset: 0.35
    modes:
      reactive: 0.4
      animated: 0.3
      unaware: 0.3
    animated:
      robot_strength: 1.0
      robot_range: 0.3
      fov: 120.0
      view_range: 4.0
      reaction_delay: 0.5
      stop_distance: 0.0
      stop_angle: 60.0
      notice_below_speed: 10.0
    animated_ranges:
      robot_strength:
      - 0.5
      - 4.0
      robot_range:
      - 0.3
      - 0.6
      fov:
      - 90.0
      - 200.0
      view_range: null
      reaction_delay:
      - 0.0
      - 1.0
      stop_distance:
      - 0.0
      - 1.5
      stop_angle:
      - 60.0
      - 150.0
      notice_below_speed: null
    reactive_ranges:
      robot_strength:
      - 2.0
      - 6.0
      robot_range:
      - 0.45
      - 0.8
    encounters:
      pause_prob: 0.3
      pause_time:
      - 1.0
      - 5.0
      start_delay:
      - 0.0
      - 5.0
      group_prob: 0.3
      group_spacing:
      - 0.55
      - 0.75
      head_on_prob: 0.5
      crossing_prob: 0.5
      robot_speed: 0.2
  world:
    kinds:
    - straight
    - L
    - T
    kind_probs:
    - 1.0
    - 1.0
    - 1.0
    width:
    - 1.4
    - 3.0
    arm_length:
    - 4.0
    - 8.0
    obstacles:
    - 2
    - 6
    max_obstacles: 6
    obstacle_size:
    - 0.15
    - 0.25
    box_prob: 0.5
    min_gap: 0.9
    end_margin: 0.6
    route_length:
    - 3.0
    - 10.0
    start_clearance: 1.2
    start_yaw_noise: 1.0471975511965976
    lateral_jitter: 0.2
    building:
      passage_prob: 0.5
      passage_width:
      - 0.9
      - 1.2
      passage_length:
      - 0.15
      - 1.5
      recess_prob: 0.25
      recess_width:
      - 1.0
      - 2.5
      recess_depth:
      - 0.3
      - 1.0
      dead_end_prob: 0.15
      dead_end_width:
      - 0.9
      - 1.6
      dead_end_depth:
      - 1.5
      - 3.5
      stub_arm_prob: 0.3
      stub_arm_length:
      - 1.5
      - 3.0
      open_junction_prob: 0.3
      open_junction_size:
      - 3.0
      - 6.0
      furniture_share: 0.8
      furniture_weights:
      - 1.0
      - 1.5
      - 1.0
      - 1.5
      bed_size:
      - 1.9
      - 2.1
      bed_width:
      - 0.85
      - 1.0
      cart_size:
      - 0.6
      - 0.9
      cart_width:
      - 0.4
      - 0.6
      desk_size:
      - 1.2
      - 1.6
      desk_width:
      - 0.6
      - 0.8
      chair_radius:
      - 0.2
      - 0.3
  planner:
    resolution: 0.2
    size:
    - 96
    - 96
    blocked_distance: 0.25
    clearance_cost: 2.0
    clearance_scale: 0.4
    lookahead: 1.5
  reward:
    progress: 4.0
    goal: 60.0
    collision: -100.0
    timeout: -40.0
    near: -0.125
    near_range: 1.2
    near_anchor: 0.101
    close: -0.1
    close_speed: 0.22
    reg_const: -0.04
    reg_turn: -0.1
    reg_turn_free: 1.2
    reg_slow: -0.02
    reg_slow_speed: 0.05
    reg_dv: -0.05
    reg_dv_scale: 0.6
    reg_dw: -0.05
    reg_dw_scale: 7.5
observation:
  grid:
    size: 64
    resolution: 0.25
  scalars:
    goal_distance_scale: 2.5
  prediction:
    horizon: 4.0
    step: 0.2
    include_now: true
    speed_cap: 0.7
    isotropic_speed: 0.05
    sigma_a: 0.5
    s_a:
    - 1.0
    - 0.15
    s_v:
    - 1.0
    - 0.25
    eps: 0.0001
    lambda_min: 0.0001
    lambda_max:
    - 0.64
    - 0.09
    chi2_max: 6.25
  history: 4
  drl_vo:
    map_size: 80
    map_resolution: 0.125
    velocity_scale: 2.0
    frames: 10
    lidar_fov: 180.0
    lidar_bins: 80
    range_scale: null
    goal_scale: 2.0
  backend: auto
  name: dugm
perception:
  max_tracks: 96
  max_clusters: 64
  backend: auto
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
model:
  name: grid_scalar
  grid:
    channels:
    - 16
    - 32
    - 32
    kernels:
    - 4
    - 3
    - 3
    strides:
    - 4
    - 2
    - 2
    out: 128
  history:
    channels:
    - 16
    - 32
    - 32
    kernels:
    - 7
    - 5
    - 3
    strides:
    - 3
    - 2
    - 2
    out: 128
  scalar:
  - 32
  fusion: 128
  trunk:
  - 128
  activation: relu
  init_log_std: -0.5
  head_init_scale: 0.01
stage:
  name: nominal
  _target_: dugmr.stages.nominal_ppo.run
  num_envs: 64
  frames_per_batch: 4096
  total_frames: 3000000
  num_threads: 1
  collector:
    kind: single
    workers: 2
    exclude_keys:
    - scan
    - tracks
    - truth
    - final_goal
  ppo:
    lr: 0.0005
    anneal_lr: true
    gamma: 0.99
    lmbda: 0.95
    clip_epsilon: 0.2
    entropy_coef: 0.0005
    critic_coef: 0.5
    loss_critic_type: l2
    clip_value: null
    epochs: 3
    minibatch_size: 512
    max_grad_norm: 0.5
    normalize_advantage: true
    reward_scale: 0.1
    adam_eps: 1.0e-05
  eval:
    every: 40
    episodes: 64
    seed: 10007
    max_steps: 600
    final: true
  checkpoint:
    every: 10
  log:
    window: 200
    curve_every: 10
  progress: false
  init_from: checkpoints/dugm/nominal.pt
validation:
  env:
    dt: 0.1
    goal_tolerance: 0.25
    collision_distance: 0.19
    max_steps: 600
    world_file: null
    backend: auto
    world_pool: 64
    robot:
      radius: 0.089
      v_max: 0.22
      w_max: 2.84
      acc_v: 0.6
      acc_w: 7.5
    lidar:
      num_beams: 360
      range_min: 0.16
      range_max: 8.0
      noise_std:
      - 0.005
      - 0.02
      dropout:
      - 0.0
      - 0.03
    pedestrians:
      count:
      - 3
      - 5
      max_count: 5
      radius:
      - 0.2
      - 0.28
      speed:
      - 0.3
      - 0.9
      tau: 0.5
      agent_strength: 2.0
      agent_range: 0.3
      anisotropy: 0.35
      evasion: 0.4
      slide: 1.0
      robot_strength: 4.0
      robot_range: 0.6
      wall_strength: 4.0
      wall_range: 0.15
      max_speed_factor: 1.3
      waypoint_tolerance: 0.4
      wait_time:
      - 0.0
      - 2.0
      lateral_offset: 0.35
      modes:
        reactive: 0.2
        animated: 0.4
        unaware: 0.4
      animated:
        robot_strength: 1.0
        robot_range: 0.3
        fov: 120.0
        view_range: 4.0
        reaction_delay: 0.5
        stop_distance: 0.0
        stop_angle: 60.0
        notice_below_speed: 10.0
      animated_ranges:
        robot_strength:
        - 0.5
        - 4.0
        robot_range:
        - 0.3
        - 0.6
        fov:
        - 90.0
        - 200.0
        view_range: null
        reaction_delay:
        - 0.0
        - 1.0
        stop_distance:
        - 0.0
        - 1.5
        stop_angle:
        - 60.0
        - 150.0
        notice_below_speed: null
      reactive_ranges:
        robot_strength:
        - 2.0
        - 6.0
        robot_range:
        - 0.45
        - 0.8
      encounters:
        pause_prob: 0.3
        pause_time:
        - 1.0
        - 5.0
        start_delay:
        - 0.0
        - 5.0
        group_prob: 0.3
        group_spacing:
        - 0.55
        - 0.75
        head_on_prob: 0.5
        crossing_prob: 0.5
        robot_speed: 0.2
    world:
      kinds:
      - straight
      - L
      - T
      kind_probs:
      - 1.0
      - 1.0
      - 1.0
      width:
      - 1.4
      - 3.0
      arm_length:
      - 4.0
      - 8.0
      obstacles:
      - 2
      - 6
      max_obstacles: 6
      obstacle_size:
      - 0.15
      - 0.25
      box_prob: 0.5
      min_gap: 0.9
      end_margin: 0.6
      route_length:
      - 3.0
      - 10.0
      start_clearance: 1.2
      start_yaw_noise: 1.0471975511965976
      lateral_jitter: 0.2
      building:
        passage_prob: 0.5
        passage_width:
        - 0.9
        - 1.2
        passage_length:
        - 0.15
        - 1.5
        recess_prob: 0.25
        recess_width:
        - 1.0
        - 2.5
        recess_depth:
        - 0.3
        - 1.0
        dead_end_prob: 0.15
        dead_end_width:
        - 0.9
        - 1.6
        dead_end_depth:
        - 1.5
        - 3.5
        stub_arm_prob: 0.3
        stub_arm_length:
        - 1.5
        - 3.0
        open_junction_prob: 0.3
        open_junction_size:
        - 3.0
        - 6.0
        furniture_share: 0.8
        furniture_weights:
        - 1.0
        - 1.5
        - 1.0
        - 1.5
        bed_size:
        - 1.9
        - 2.1
        bed_width:
        - 0.85
        - 1.0
        cart_size:
        - 0.6
        - 0.9
        cart_width:
        - 0.4
        - 0.6
        desk_size:
        - 1.2
        - 1.6
        desk_width:
        - 0.6
        - 0.8
        chair_radius:
        - 0.2
        - 0.3
    planner:
      resolution: 0.2
      size:
      - 96
      - 96
      blocked_distance: 0.25
      clearance_cost: 2.0
      clearance_scale: 0.4
      lookahead: 1.5
    reward:
      progress: 4.0
      goal: 60.0
      collision: -100.0
      timeout: -40.0
      near: -0.125
      near_range: 1.2
      near_anchor: 0.101
      close: -0.1
      close_speed: 0.22
      reg_const: -0.04
      reg_turn: -0.1
      reg_turn_free: 1.2
      reg_slow: -0.02
      reg_slow_speed: 0.05
      reg_dv: -0.05
      reg_dv_scale: 0.6
      reg_dw: -0.05
      reg_dw_scale: 7.5
  name: building
logger:
  name: csv
  _target_: dugmr.loggers.CSVLogger
  flush_every: 1
seed: 0
validation_seed: 10007
device: cpu
run_dir: runs/nominal_building_ft_s0
resume: null
