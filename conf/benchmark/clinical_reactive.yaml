# benchmark=clinical_reactive: the clinical floor with every pedestrian reactive (the social force includes the
# robot: robot_strength 4.0, robot_range 0.6, as in training). Everything else as benchmark=clinical.
defaults:
  - clinical
  - _self_
name: clinical_reactive
pedestrians:
  modes: {reactive: 1.0, animated: 0.0, unaware: 0.0}
