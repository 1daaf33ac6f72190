# OGM: static occupancy only, [U_t, S_t].
defaults:
  - /observation_common/default@_here_
  - _self_

name: ogm
