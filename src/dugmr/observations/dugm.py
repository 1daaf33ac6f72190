"""DUGM: the paper's dynamic uncertainty grid map, channels [U_t, C_t] (Eq. obs-grid-branch).

``C_t = max(S_t, D_t)`` (Eq. dugm-visible-cost-main) with D_t the rasterised track predictions of
:func:`dugmr.observations.prediction.predict` (Eqs. dugm-predicted-centre, dugm-directional-variance,
dugm-effective-covariance, dugm-gaussian-diffusion).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from dugmr.observations.base import GRID_DTYPE, ObservationTransform
from dugmr.observations.prediction import dugm_map


class DUGM(ObservationTransform):
    """Uncertainty-aware dynamic grid map from the scan and the Kalman tracks."""

    name = "dugm"
    channels = 2
    needs_tracks = True

    def dynamic_map(self, td: TensorDictBase) -> torch.Tensor:
        """D_t [B, N, N] float32."""
        mean, cov, valid = td.get(("tracks", "mean")), td.get(("tracks", "cov")), td.get(("tracks", "valid"))
        d = dugm_map(mean, cov, valid, self.cfg.prediction, self.cfg.grid, self.cfg.backend)
        return d.to(td.get("scan").device)

    def compute(self, td: TensorDictBase) -> torch.Tensor:
        s, u = self.scan_grid.to(td.device or "cpu").maps(self.check_scan(td.get("scan")), self.cfg.backend)
        c = torch.maximum(s, self.dynamic_map(td))
        return torch.stack([u, c], dim=1).to(GRID_DTYPE)
