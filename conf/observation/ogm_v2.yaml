# OGM-V2: [U_t, S_t, v_x, v_y], track velocities / 0.70 m/s at the track cells.
defaults:
  - /observation_common/default@_here_
  - _self_

name: ogm_v2
