"""LiDAR history: the four most recent scans, oldest to newest (paper, recovery ablation).

``("observation", "history")`` [B, 2K, R] float16 (K = ``history`` frames): for frame k (0 = oldest)
channel 2k is the range divided by the maximum range (invalid beams read 1.0) and channel 2k + 1 is 1 for a
valid beam and 0 for an invalid one, so invalid returns are explicit rather than confused with far ones.
At an episode's reset the buffer is filled with copies of the first scan.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded

from dugmr.observations.base import GRID_DTYPE, ObservationTransform


class LidarHistory(ObservationTransform):
    """Stacked recent scans with explicit validity."""

    name = "lidar_history"
    out_key = ("observation", "history")

    def __init__(self, *args, **kwargs) -> None:  # noqa: D107
        super().__init__(*args, **kwargs)
        self._buffer: torch.Tensor | None = None  # [B, K, 2, R]
        self._pending: torch.Tensor | None = None  # [B] envs whose buffer refills at the next frame

    def _array_spec(self, batch: Sequence[int], device: torch.device | None) -> Bounded:
        k = self.cfg.history
        return Bounded(low=0.0, high=1.0, shape=(*batch, 2 * k, self.num_beams), dtype=GRID_DTYPE, device=device)

    def reset_state(self, mask: torch.Tensor | None) -> None:
        if self._buffer is None or mask is None:
            self._buffer = None
            return
        self._pending = mask.to(self._buffer.device) if self._pending is None else self._pending | mask

    def compute(self, td: TensorDictBase) -> torch.Tensor:
        scan = self.check_scan(td.get("scan"))
        valid = torch.isfinite(scan)
        rng = self.env_cfg.lidar.range_max
        frame = torch.stack([torch.where(valid, scan / rng, torch.ones_like(scan)).clamp(0, 1), valid.float()], 1)
        k = self.cfg.history
        if self._buffer is None or self._buffer.shape[0] != scan.shape[0]:
            self._buffer = frame[:, None].expand(-1, k, -1, -1).clone()
        else:
            buf = torch.cat([self._buffer[:, 1:], frame[:, None]], dim=1)
            if self._pending is not None:
                fresh = frame[:, None].expand(-1, k, -1, -1)
                buf = torch.where(self._pending[:, None, None, None], fresh, buf)
            self._buffer = buf
        self._pending = None
        b = scan.shape[0]
        return self._buffer.reshape(b, 2 * k, -1).to(GRID_DTYPE)
