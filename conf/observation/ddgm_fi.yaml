# DDGM+FI: DDGM with the fixed inflation diag(0.64, 0.09) in the motion-aligned basis.
defaults:
  - /observation_common/default@_here_
  - _self_

name: ddgm_fi
