# Settings shared by every observation representation: dugmr.observations.config.ObservationConfig.
# Grid 64 x 64 at 0.25 m; prediction constants of the paper's Eqs. dugm-* (docs/observations.md says which
# are the paper's and which are ours). tests/test_conf.py keeps this file equal to the dataclass defaults.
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
backend: auto
