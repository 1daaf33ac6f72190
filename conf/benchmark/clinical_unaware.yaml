# benchmark=clinical_unaware: the clinical floor with pedestrians that ignore the robot entirely (they walk their
# routes and avoid each other and the walls; a standing robot is walked into). Everything else as benchmark=clinical.
defaults:
  - clinical
  - _self_
name: clinical_unaware
pedestrians:
  modes: {reactive: 0.0, animated: 0.0, unaware: 1.0}
