"""LiDAR history: the four most recent scans, oldest to newest (paper, recovery ablation).

``("observation", "history")`` [B, 2K, R] float16 (K = ``history`` frames): for frame k (0 = oldest)
channel 2k is the range divided by the maximum range (invalid beams read 1.0) and channel 2k + 1 is 1 for a
valid beam and 0 for an invalid one, so invalid returns are explicit rather than confused with far ones.
At an episode's reset the buffer is filled with copies of the first scan; at a partial reset the other
environments' buffers stay as they are (no frame is added for them: the next step adds theirs).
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
    state_attrs = ("_buffer",)

    def __init__(self, *args, **kwargs) -> None:  # noqa: D107
        super().__init__(*args, **kwargs)
        self._buffer: torch.Tensor | None = None  # [B, K, 2, R]

    def _array_spec(self, batch: Sequence[int], device: torch.device | None) -> Bounded:
        k = self.cfg.history
        return Bounded(low=0.0, high=1.0, shape=(*batch, 2 * k, self.num_beams), dtype=GRID_DTYPE, device=device)

    def reset_state(self, mask: torch.Tensor | None) -> None:
        if mask is None:
            self._buffer = None  # a full reset: compute_reset refills every row

    def _frame(self, td: TensorDictBase) -> torch.Tensor:
        """[B, 2, R]: normalised range (invalid beams 1.0) and validity of the scan in ``td``."""
        scan = self.check_scan(td.get("scan"))
        valid = torch.isfinite(scan)
        rng = self.env_cfg.lidar.range_max
        return torch.stack([torch.where(valid, scan / rng, torch.ones_like(scan)).clamp(0, 1), valid.float()], 1)

    def _out(self) -> torch.Tensor:
        assert self._buffer is not None
        return self._buffer.reshape(self._buffer.shape[0], 2 * self.cfg.history, -1).to(GRID_DTYPE)

    def compute_reset(self, td: TensorDictBase, mask: torch.Tensor | None) -> torch.Tensor:
        frame = self._frame(td)
        fresh = frame[:, None].expand(-1, self.cfg.history, -1, -1)
        if mask is None or self._buffer is None or self._buffer.shape[0] != frame.shape[0]:
            self._buffer = fresh.clone()
        else:  # only the reset rows start over; the others keep their frames
            self._buffer = torch.where(mask.to(frame.device)[:, None, None, None], fresh, self._buffer)
        return self._out()

    def compute(self, td: TensorDictBase) -> torch.Tensor:
        frame = self._frame(td)
        if self._buffer is None or self._buffer.shape[0] != frame.shape[0]:
            return self.compute_reset(td, None)
        self._buffer = torch.cat([self._buffer[:, 1:], frame[:, None]], dim=1)
        return self._out()
