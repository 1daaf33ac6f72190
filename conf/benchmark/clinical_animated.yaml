# benchmark=clinical_animated: the clinical floor with every pedestrian animated (docs/worlds.md): it notices the
# robot only inside a 180 deg forward view, after 0.2 s of continuous sight, and then avoids it with A = 2.0 m/s^2,
# B = 0.3 m (the reactive ones: 4.0, 0.6). PROVISIONAL calibration point: the best of the screen in
# docs/calibration.md (30 tasks, seed 0, DWA and ORCA only; Nav2 MPPI and the 3-seed confirmation are still to
# run). When the calibration is complete, the chosen condition becomes benchmark=clinical's default.
defaults:
  - clinical
  - _self_
name: clinical_animated
pedestrians:
  modes: {reactive: 0.0, animated: 1.0, unaware: 0.0}
  animated: {robot_strength: 2.0, robot_range: 0.3, fov: 180.0, view_range: 4.0, reaction_delay: 0.2}
