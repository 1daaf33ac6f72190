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

    def dynamic_map(self, td: TensorDictBase, out: torch.Tensor | None = None) -> torch.Tensor:
        """D_t [B, N, N] float32; with ``out`` (a grid holding S_t in channel 1), C_t = max(S_t, D_t) there."""
        mean, cov, valid = td.get(("tracks", "mean")), td.get(("tracks", "cov")), td.get(("tracks", "valid"))
        d = dugm_map(mean, cov, valid, self.cfg.prediction, self.cfg.grid, self.cfg.backend, out=out, channel=1)
        return d.to(td.get("scan").device)

    def compute(self, td: TensorDictBase) -> torch.Tensor:
        grid = self.new_grid(td)
        self.scan_grid.to(grid.device).maps(self.check_scan(td.get("scan")), self.cfg.backend, out=grid)
        self.dynamic_map(td, out=grid)  # channel 1: S_t -> C_t = max(S_t, D_t) (Eq. dugm-visible-cost-main)
        return grid.to(GRID_DTYPE)
