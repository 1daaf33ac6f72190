"""OGM-V2: OGM plus sparse velocity channels, [U_t, S_t, v_x, v_y] (paper, observation ablation).

Each confirmed track writes its estimated velocity (robot frame, over ground) divided by the speed cap
(0.70 m/s) and clipped to [-1, 1] into the cell of its current position; cells without a track hold 0.
Tracks sharing a cell are averaged (deterministic, unlike a plain scatter).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from dugmr.observations.base import GRID_DTYPE, ObservationTransform
from dugmr.observations.grid import point_to_cell


class OGMV2(ObservationTransform):
    """Occupancy grid with sparse track-velocity channels."""

    name = "ogm_v2"
    channels = 4
    low = -1.0
    needs_tracks = True

    def compute(self, td: TensorDictBase) -> torch.Tensor:
        grid = self.new_grid(td)
        s, _ = self.scan_grid.to(grid.device).maps(self.check_scan(td.get("scan")), self.cfg.backend, out=grid)
        mean = td.get(("tracks", "mean"))
        valid = td.get(("tracks", "valid"))
        b, n = s.shape[0], self.cfg.grid.size
        row, col, inside = point_to_cell(mean[..., 0:2], self.cfg.grid)
        keep = (valid & inside).float()
        flat = row * n + col
        vel = (mean[..., 2:4] / self.cfg.prediction.speed_cap).clamp(-1.0, 1.0) * keep[..., None]
        count = torch.zeros(b, n * n, device=s.device).scatter_add_(1, flat, keep)
        vx = torch.zeros(b, n * n, device=s.device).scatter_add_(1, flat, vel[..., 0])
        vy = torch.zeros(b, n * n, device=s.device).scatter_add_(1, flat, vel[..., 1])
        denom = count.clamp(min=1.0)
        grid[:, 2] = (vx / denom).reshape(b, n, n)
        grid[:, 3] = (vy / denom).reshape(b, n, n)
        return grid.to(GRID_DTYPE)
