# Training worlds that cover what a building contains (docs/worlds.md "Building features", docs/training.md).
# Still the paper's procedural families (straight, L, T; corridor geometry, start-goal, pedestrian motion and
# LiDAR noise randomised at reset); this file only adds deltas to corridor.yaml. Every field is validated on
# load (src/dugmr/sim/config.py: BuildingConfig, EncounterConfig), and corridor.yaml's defaults switch all of
# it off, so `env=corridor` stays the distribution the committed checkpoints were trained on.
#   dugmr stage=nominal env=building validation=building          # train here, validate with non-yielding peds
defaults:
  - corridor
  - _self_

world:
  # Narrow service corridors as well as wide ones: 1.6 m was the narrowest before, and a policy that never
  # saw less than 1.6 m met its first 1 m gap in a doorway.
  width: [1.4, 3.0]
  # More clutter, most of it furniture along the walls (beds, carts, desks, chairs: building.furniture_*).
  obstacles: [2, 6]
  max_obstacles: 6
  # Generic boxes and circles stay small: with 1.4 m corridors they must leave min_gap beside them.
  obstacle_size: [0.15, 0.25]
  # An obstacle leaves at least a doorway's clear width (0.9 m) beside it, not the 0.7 m minimum of the
  # planner: furniture narrows a corridor, it does not make it narrower than its doors.
  min_gap: 0.9
  building:
    # Doorways and narrow passages (0.9-1.2 m clear width) across half of the route arms: where a
    # corridor-trained policy collided; depth 0.15 m (a door in a wall) to 1.5 m (a narrow passage).
    passage_prob: 0.5
    passage_width: [0.9, 1.2]
    passage_length: [0.15, 1.5]
    # Recesses (door niches, alcoves) and dead-end side corridors in the side walls: geometry the LiDAR sees
    # and the planner passes by; a dead end invites a greedy policy into a pocket with no way out.
    recess_prob: 0.25
    recess_width: [1.0, 2.5]
    recess_depth: [0.3, 1.0]
    dead_end_prob: 0.15
    dead_end_width: [0.9, 1.6]
    dead_end_depth: [1.5, 3.5]
    # A short dead-end arm where the junction has none: the way straight on ends, the route turns.
    stub_arm_prob: 0.3
    stub_arm_length: [1.5, 3.0]
    # Open areas (halls, waiting areas) at the junction: wide space where pedestrians cross from any side.
    open_junction_prob: 0.3
    open_junction_size: [3.0, 6.0]
    # 80 % of the obstacles are furniture of realistic sizes (m), against a wall, long side along it.
    furniture_share: 0.8
    furniture_weights: [1.0, 1.5, 1.0, 1.5]   # bed, cart, desk, chair: carts and chairs are the commonest
    bed_size: [1.9, 2.1]        # hospital bed, length
    bed_width: [0.85, 1.0]
    cart_size: [0.6, 0.9]       # linen, medication, supply carts; a wheelchair is about this size
    cart_width: [0.4, 0.6]
    desk_size: [1.2, 1.6]       # desks, counters, benches
    desk_width: [0.6, 0.8]
    chair_radius: [0.2, 0.3]    # chairs, bins, plant pots (circles)
pedestrians:
  # Three to five pedestrians as in the paper (corridor.yaml). Denser crowds are an optional curriculum only:
  # env=building_dense (5-8), e.g. for a fine-tuning phase; not the default training distribution.
  # Behaviour drawn per pedestrian at every reset: a policy must not count on people stepping aside.
  # reactive = social force with the robot term (yields), animated = notices the robot late and little,
  # unaware = never yields (docs/worlds.md "Pedestrian behaviour").
  modes:
    reactive: 0.4
    animated: 0.3
    unaware: 0.3
  # Perception drawn per pedestrian at every reset (PedestrianConfig.animated_ranges / reactive_ranges): a
  # broad band around the uncalibrated model (conf/env/corridor.yaml) and the screens of docs/calibration.md,
  # never centred on the benchmark's calibrated point (the held-out benchmark tasks do not tune training).
  animated_ranges:
    robot_strength: [0.5, 4.0]   # m/s^2: from a faint nudge to the reactive pedestrians' full push
    robot_range: [0.3, 0.6]      # m: the agents' B (0.3) up to the reactive robot B_r (0.6)
    fov: [90.0, 200.0]           # deg: tunnel vision to a wide human field of view
    view_range: null             # m: the scalar (4.0); a range adds little beyond fov and delay
    reaction_delay: [0.0, 1.0]   # s: notices at once to a second late (0-10 steps)
    stop_distance: [0.0, 1.5]    # m: never stops to stops well short of the robot
    stop_angle: [60.0, 150.0]    # deg: only a robot straight ahead to one anywhere in front
    notice_below_speed: null     # m/s: the scalar (noticed at any speed); speed-gating stays a benchmark screen
  reactive_ranges:
    robot_strength: [2.0, 6.0]   # m/s^2: about the reactive A_r = 4.0 (pedestrians.robot_strength): weaker and stronger yielders
    robot_range: [0.45, 0.8]     # m: about the reactive B_r = 0.6: some give a wider berth, some a narrower
  encounters:
    # Someone stops at the junction for 1-5 s (a standing person in the robot's way).
    pause_prob: 0.3
    pause_time: [1.0, 5.0]
    # Arrivals spread in time: a pedestrian may stand up to 5 s before walking.
    start_delay: [0.0, 5.0]
    # Pairs walking abreast (a wider obstacle that does not split for the robot).
    group_prob: 0.3
    group_spacing: [0.55, 0.75]
    # A pedestrian coming down the robot's route face to face (also through a doorway on the way).
    head_on_prob: 0.5
    # A pedestrian crossing the route at the junction, timed to arrive with the robot.
    crossing_prob: 0.5
    robot_speed: 0.2
