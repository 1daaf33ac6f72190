"""OGM: static occupancy only, channels [U_t, S_t] (paper, observation ablation)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from dugmr.observations.base import GRID_DTYPE, ObservationTransform


class OGM(ObservationTransform):
    """Occupancy grid map: the unsafe map and the scan endpoints, no dynamic information.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> env = TransformedEnv(dugmr.make_env(2), OGM())
        >>> env.reset()["observation", "grid"].shape
        torch.Size([2, 2, 64, 64])
    """

    name = "ogm"
    channels = 2

    def compute(self, td: TensorDictBase) -> torch.Tensor:
        grid = self.new_grid(td)
        self.scan_grid.to(grid.device).maps(self.check_scan(td.get("scan")), self.cfg.backend, out=grid)
        return grid.to(GRID_DTYPE)
