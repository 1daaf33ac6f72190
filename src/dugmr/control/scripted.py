"""Scripted goal seeking: pursuit of the planner's local goal, no learning and no obstacle avoidance.

The robot the demo stage renders, the ``scripted`` motion of the tracking evaluation
(``dugmr.benchmark.tracking``), the figure scripts and the tests drive with this one controller.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from dugmr.control.base import Controller
from dugmr.sim.config import RobotConfig


class GoalSeekingController(Controller):
    """Turn towards the local goal (robot frame), drive at full speed when facing it.

    ``a_w = clip(3 bearing / pi, -1, 1)``; ``a_v = 1`` (v_max) while ``|bearing| < 0.6`` rad, else ``-1``
    (v = 0: turn in place). Stateless; reads only ``local_goal``.
    """

    def __init__(self, robot: RobotConfig | None = None) -> None:
        super().__init__(in_keys=["local_goal"], robot=robot)

    def act(self, td: TensorDictBase) -> torch.Tensor:
        local_goal = td["local_goal"]
        bearing = torch.atan2(local_goal[:, 1], local_goal[:, 0])
        a_w = (1.5 * bearing / torch.pi * 2).clamp(-1, 1)
        a_v = torch.where(bearing.abs() < 0.6, torch.ones_like(bearing), -torch.ones_like(bearing))
        return torch.stack([a_v, a_w], dim=-1)
