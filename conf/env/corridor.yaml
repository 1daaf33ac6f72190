# Simulator configuration: every field of dugmr.sim.config.EnvConfig, with its default.
# Each value is validated on load (a wrong name or range fails with the field's name); the docstrings in
# src/dugmr/sim/config.py (reward: src/dugmr/rewards.py) and docs/simulator.md give the source of each constant.
# tests/test_conf.py keeps this file equal to the dataclass defaults.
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
  modes:                  # behaviour-mode shares (docs/worlds.md); training: every pedestrian reactive
    reactive: 1.0
    animated: 0.0
    unaware: 0.0
  animated:               # how an animated pedestrian perceives the robot (late, little, only ahead)
    robot_strength: 1.0   # m/s^2 (agents: 2.0)
    robot_range: 0.3      # m
    fov: 120.0            # deg, full angle
    view_range: 4.0       # m
    reaction_delay: 0.5   # s of continuous sight before reacting
    stop_distance: 0.0    # m; > 0: stops while the noticed robot stands on its way within this distance
    stop_angle: 60.0      # deg, full angle about the walking direction that counts as "on its way"
    notice_below_speed: 10.0  # m/s; the robot is noticed only while its executed speed is at most this (10: always)
  animated_ranges:        # per-pedestrian [low, high] of the animated fields above, drawn at every reset of a
    robot_strength: null  #   procedural world; null = the scalar for everyone (all null here: conf/env/building.yaml)
    robot_range: null
    fov: null
    view_range: null
    reaction_delay: null
    stop_distance: null
    stop_angle: null
    notice_below_speed: null
  reactive_ranges:        # the same for the reactive pedestrians' robot term (robot_strength, robot_range above)
    robot_strength: null
    robot_range: null
  encounters:             # procedural pedestrians' scripts (EncounterConfig); all off here: conf/env/building.yaml
    pause_prob: 0.0       # per pedestrian: stops pause_time s at the junction
    pause_time: [1.0, 5.0]
    start_delay: [0.0, 0.0]   # s standing before walking, per pedestrian
    group_prob: 0.0       # per pair of slots: walk abreast, group_spacing m apart
    group_spacing: [0.55, 0.75]
    head_on_prob: 0.0     # per world: slot 0 walks the robot's route from its goal to its start
    crossing_prob: 0.0    # per world: slot 2 crosses the route at the junction, timed with the robot
    robot_speed: 0.2      # m/s assumed to time the crossing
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
  - 1.6
  - 3.0
  arm_length:
  - 4.0
  - 8.0
  obstacles:
  - 1
  - 4
  max_obstacles: 4
  obstacle_size:
  - 0.15
  - 0.4
  box_prob: 0.5
  min_gap: 0.7
  end_margin: 0.6
  route_length:
  - 3.0
  - 10.0
  start_clearance: 1.2
  start_yaw_noise: 1.0471975511965976
  lateral_jitter: 0.2
  building:               # doorways, recesses, dead ends, halls, furniture (BuildingConfig); all off here:
    passage_prob: 0.0     #   conf/env/building.yaml turns them on and says why
    passage_width: [0.9, 1.2]
    passage_length: [0.15, 1.5]
    recess_prob: 0.0
    recess_width: [1.0, 2.5]
    recess_depth: [0.3, 1.0]
    dead_end_prob: 0.0
    dead_end_width: [0.9, 1.6]
    dead_end_depth: [1.5, 3.5]
    stub_arm_prob: 0.0
    stub_arm_length: [1.5, 3.0]
    open_junction_prob: 0.0
    open_junction_size: [3.0, 6.0]
    furniture_share: 0.0
    furniture_weights: [1.0, 1.0, 1.0, 1.0]   # bed, cart, desk, chair
    bed_size: [1.9, 2.1]
    bed_width: [0.85, 1.0]
    cart_size: [0.6, 0.9]
    cart_width: [0.4, 0.6]
    desk_size: [1.2, 1.6]
    desk_width: [0.6, 0.8]
    chair_radius: [0.2, 0.3]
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
