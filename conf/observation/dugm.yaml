# DUGM (paper): [U_t, max(S_t, D_t)], D_t the uncertainty-aware Gaussian track predictions.
defaults:
  - /observation_common/default@_here_
  - _self_

name: dugm
