"""The robot-centric grid every map shares, and the current-scan maps S_t and U_t.

Convention (drawn in docs/observations.md), for ``N = size`` cells of ``res`` metres:

* robot frame: x forward, y left, origin at the robot centre, which sits on the corner shared by the four
  central cells;
* row ``i`` runs from the front (i = 0, x = +N res / 2) to the back, column ``j`` from the left (j = 0,
  y = +N res / 2) to the right, so the grid drawn as an image shows the robot looking up;
* cell centre ``g_ij = ((N/2 - 0.5 - i) res, (N/2 - 0.5 - j) res)``;
* a point (x, y) falls in row ``floor(N/2 - x / res)`` and column ``floor(N/2 - y / res)``, so the grid
  covers ``(-N res / 2, N res / 2]`` on each axis (cell edges belong to the cell in front / to the left).

S_t (endpoint map): 1 in every cell holding the endpoint of a valid beam. U_t (unsafe map, Eq.
obs-grid-branch channel 0): 1 unless the cell is observed free. A cell is observed free when the beam
through its centre is valid and reaches beyond the centre by more than half a cell diagonal, and the cell
holds no endpoint; cells under the robot's footprint are free. Invalid beams (``inf``: no return within
range, or dropped) give no free-space evidence, so what they cross stays unsafe (paper). The beam through a
cell is the one nearest the direction of its centre: a fixed table, since grid and beams share the robot
frame, so U_t costs one gather per cell.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from dugmr.observations.config import GridConfig, ScalarConfig

try:
    from numba import njit, prange

    NUMBA = True
except ImportError:  # pragma: no cover
    NUMBA = False

if NUMBA:

    @njit(parallel=True, cache=True)
    def _maps_kernel(scan, beam, r_cell, half_diag, footprint, cos, sin, n, res, s_out, u_out):  # pragma: no cover
        n_env, n_beam = scan.shape
        half = n / 2.0
        for b in prange(n_env):
            for k in range(n * n):
                s_out[b, k] = 0.0
            for i in range(n_beam):
                r = scan[b, i]
                if not math.isfinite(r):
                    continue
                row = math.floor(half - r * cos[i] / res)
                col = math.floor(half - r * sin[i] / res)
                if row >= 0 and row < n and col >= 0 and col < n:
                    s_out[b, int(row) * n + int(col)] = 1.0
            for k in range(n * n):
                r = scan[b, beam[k]]
                free = (math.isfinite(r) and r > r_cell[k] + half_diag) or footprint[k]
                u_out[b, k] = 0.0 if (free and s_out[b, k] < 0.5) else 1.0


def cell_centres(cfg: GridConfig, device: torch.device | str = "cpu") -> torch.Tensor:
    """Cell centres [N, N, 2] (x, y) in the robot frame, indexed [row, col]."""
    n, res = cfg.size, cfg.resolution
    k = torch.arange(n, dtype=torch.float32, device=device)
    x = (n / 2 - 0.5 - k) * res  # by row
    y = (n / 2 - 0.5 - k) * res  # by column
    return torch.stack(torch.meshgrid(x, y, indexing="ij"), dim=-1)


def point_to_cell(xy: torch.Tensor, cfg: GridConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(row, col, inside) of robot-frame points [..., 2]; row/col are clamped where ``inside`` is False."""
    n, res = cfg.size, cfg.resolution
    row = torch.floor(n / 2 - xy[..., 0] / res)
    col = torch.floor(n / 2 - xy[..., 1] / res)
    inside = (row >= 0) & (row < n) & (col >= 0) & (col < n) & torch.isfinite(xy).all(-1)
    return row.clamp(0, n - 1).long(), col.clamp(0, n - 1).long(), inside


class ScanGrid:
    """Computes S_t and U_t [B, N, N] from scans [B, R] (beam i at 2 pi i / R, counter-clockwise)."""

    def __init__(self, cfg: GridConfig, num_beams: int, robot_radius: float, device: torch.device | str = "cpu"):
        self.cfg = cfg
        self.num_beams = num_beams
        g = cell_centres(cfg, device)  # [N, N, 2]
        ang = torch.atan2(g[..., 1], g[..., 0])
        self.beam = (torch.round(ang / (2 * math.pi / num_beams)).long() % num_beams).reshape(-1)  # [N*N]
        # float64 tables: the numba kernel and the torch path then round identically at cell boundaries
        self.r_cell = torch.linalg.vector_norm(g.double(), dim=-1).reshape(-1)  # [N*N]
        self.half_diag = cfg.resolution * math.sqrt(2) / 2
        self.footprint = self.r_cell <= robot_radius + self.half_diag
        angles = torch.arange(num_beams, dtype=torch.float64, device=device) * (2 * math.pi / num_beams)
        self.cos, self.sin = torch.cos(angles), torch.sin(angles)

    def to(self, device: torch.device | str) -> ScanGrid:
        for name in ("beam", "r_cell", "footprint", "cos", "sin"):
            setattr(self, name, getattr(self, name).to(device))
        return self

    def endpoints(self, scan: torch.Tensor) -> torch.Tensor:
        """S_t [B, N, N] float32: 1 where a valid beam ends."""
        b, n = scan.shape[0], self.cfg.size
        valid = torch.isfinite(scan)
        r = torch.where(valid, scan, torch.zeros_like(scan)).double()
        xy = torch.stack([r * self.cos, r * self.sin], dim=-1)  # [B, R, 2]
        row, col, inside = point_to_cell(xy, self.cfg)
        keep = valid & inside
        flat = torch.where(keep, row * n + col, torch.zeros_like(row))
        out = torch.zeros(b, n * n, device=scan.device)
        out.scatter_reduce_(1, flat, keep.float(), reduce="amax")  # dropped beams add 0 to cell 0: harmless
        return out.reshape(b, n, n)

    def maps(self, scan: torch.Tensor, backend: str = "auto") -> tuple[torch.Tensor, torch.Tensor]:
        """(S_t, U_t), each [B, N, N] float32 in {0, 1}; numba kernel on CPU, else :meth:`maps_torch`."""
        use_numba = backend == "numba" or (backend == "auto" and NUMBA and scan.device.type == "cpu")
        if not use_numba:
            return self.maps_torch(scan)
        b, n = scan.shape[0], self.cfg.size
        s_out = np.empty((b, n * n), dtype=np.float32)
        u_out = np.empty((b, n * n), dtype=np.float32)
        _maps_kernel(
            scan.detach().to(torch.float64).contiguous().numpy(),
            self.beam.numpy(),
            self.r_cell.numpy(),
            self.half_diag,
            self.footprint.numpy(),
            self.cos.numpy(),
            self.sin.numpy(),
            n,
            self.cfg.resolution,
            s_out,
            u_out,
        )
        return torch.from_numpy(s_out).reshape(b, n, n), torch.from_numpy(u_out).reshape(b, n, n)

    def maps_torch(self, scan: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reference (S_t, U_t) in torch, any device."""
        b, n = scan.shape[0], self.cfg.size
        s = self.endpoints(scan)
        ranges = scan.double()[:, self.beam]  # [B, N*N]; inf (invalid) never frees a cell
        valid = torch.isfinite(ranges)
        free = valid & (ranges > self.r_cell + self.half_diag)
        free = (free | self.footprint) & (s.reshape(b, -1) < 0.5)
        return s, (~free).float().reshape(b, n, n)


def scalar_state(
    local_goal: torch.Tensor, prev_command: torch.Tensor, v_max: float, w_max: float, cfg: ScalarConfig
) -> torch.Tensor:
    """q_t [B, 4]: normalised local-goal distance and bearing, previous v and w (see ScalarConfig)."""
    d = torch.linalg.vector_norm(local_goal, dim=-1)
    bearing = torch.atan2(local_goal[..., 1], local_goal[..., 0]) / math.pi
    return torch.stack(
        [
            (d / cfg.goal_distance_scale).clamp(max=1.0),
            bearing,
            prev_command[..., 0] / v_max,
            prev_command[..., 1] / w_max,
        ],
        dim=-1,
    )
