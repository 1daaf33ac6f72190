"""DDGM and DDGM+FI: deterministic dynamic grid maps, channels [U_t, max(S_t, D_t)] (paper, ablation).

DDGM uses the same tracks and the same speed-clipped rollout as DUGM but no uncertainty in the spatial
support: D_t is 1 in the cell containing each predicted centre mu(tau) and 0 elsewhere. This is the
zero-covariance limit of DUGM's rasterisation (a Gaussian whose support shrinks inside one cell), so the two
differ only in the uncertainty, which is what the ablation isolates.

DDGM+FI adds a fixed inflation equal to DUGM's clipping upper bounds: every predicted centre carries the
covariance ``B diag(0.64, 0.09) B^T`` in the motion-aligned basis (the isotropic branch's geometric mean
below 0.05 m/s), rasterised with the same chi2 support as DUGM.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from dugmr.observations.base import GRID_DTYPE, ObservationTransform
from dugmr.observations.prediction import fixed_inflation, rasterize, rasterize_centres, rollout


class DDGM(ObservationTransform):
    """Deterministic dynamic grid map (predicted centres only)."""

    name = "ddgm"
    channels = 2
    needs_tracks = True

    def dynamic_map(self, td: TensorDictBase, out: torch.Tensor) -> None:
        """C_t = max(S_t, D_t) into channel 1 of ``out`` (which holds S_t there)."""
        mu, _, _ = rollout(td.get(("tracks", "mean")).float(), self.cfg.prediction)
        d = rasterize_centres(mu, td.get(("tracks", "valid")), self.cfg.grid)
        out[:, 1] = torch.maximum(out[:, 1], d.to(out.device))

    def compute(self, td: TensorDictBase) -> torch.Tensor:
        grid = self.new_grid(td)
        self.scan_grid.to(grid.device).maps(self.check_scan(td.get("scan")), self.cfg.backend, out=grid)
        self.dynamic_map(td, grid)
        return grid.to(GRID_DTYPE)


class DDGMFI(DDGM):
    """DDGM with fixed inflation matched to DUGM's variance caps."""

    name = "ddgm_fi"

    def dynamic_map(self, td: TensorDictBase, out: torch.Tensor) -> None:
        p = self.cfg.prediction
        g = fixed_inflation(td.get(("tracks", "mean")).float(), td.get(("tracks", "valid")), p)
        rasterize(g, self.cfg.grid, p.chi2_max, self.cfg.backend, out=out, channel=1)
