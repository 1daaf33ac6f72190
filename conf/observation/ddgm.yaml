# DDGM: [U_t, max(S_t, D_t)], D_t = 1 in the cell of each predicted centre (no uncertainty).
defaults:
  - /observation_common/default@_here_
  - _self_

name: ddgm
