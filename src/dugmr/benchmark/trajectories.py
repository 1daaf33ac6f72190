"""Per-episode trajectories of an evaluation run (for the report's trajectory figures).

``TrajectoryRecorder`` follows the B episodes of one evaluation batch: the robot's position every step
and the pedestrians' every ``stride`` steps (ground truth: for pictures only, never for a controller), with
the world geometry and goal of each slot at reset. ``save`` writes one compressed ``.npz`` per run:

    robot    [E, T, 2]     float32, NaN after the episode's end
    peds     [E, T', P, 2] float16, every ``stride`` steps, NaN for absent pedestrians and after the end
    segments [E, S, 4]     float32, NaN-padded (x1, y1, x2, y2)
    circles  [E, C, 3]     float32, NaN-padded (x, y, r)
    goal     [E, 2], task [E], density [E] (str), outcome [E] (str), stride, dt
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase


class TrajectoryRecorder:
    def __init__(self, base_env: Any, stride: int = 5) -> None:
        st = base_env.world_state()
        b = int(st["pose"].shape[0])
        self.b, self.stride = b, max(1, int(stride))
        self.segments = [st["segments"][i][st["seg_mask"][i]].cpu().numpy() for i in range(b)]
        self.circles = [st["circles"][i][st["circ_mask"][i]].cpu().numpy() for i in range(b)]
        self.goal = st["goal"].cpu().numpy().copy()
        self.robot: list[np.ndarray] = [st["pose"][:, :2].cpu().numpy().copy()]
        self.peds: list[np.ndarray] = [self._peds(st["ped_pos"], st["ped_mask"], np.ones(b, bool))]
        self.t = 0

    @staticmethod
    def _peds(pos: torch.Tensor, mask: torch.Tensor, running: np.ndarray) -> np.ndarray:
        p = pos.cpu().numpy().astype(np.float32).copy()
        p[~mask.cpu().numpy()] = np.nan
        p[~running] = np.nan
        return p

    def update(self, nxt: TensorDictBase, running_before: torch.Tensor) -> None:
        """One step: ``nxt`` is the step's ``("next", ...)``, ``running_before`` [B] the slots still running."""
        run = running_before.cpu().numpy().astype(bool)
        xy = nxt.get(("truth", "robot_pose"))[:, :2].cpu().numpy().astype(np.float32).copy()
        xy[~run] = np.nan
        self.robot.append(xy)
        self.t += 1
        if self.t % self.stride == 0:
            self.peds.append(self._peds(nxt.get(("truth", "ped_pos")), nxt.get(("truth", "ped_mask")), run))

    def arrays(self) -> dict[str, Any]:
        return {
            "robot": np.stack(self.robot, 1),
            "peds": np.stack(self.peds, 1),
            "segments": self.segments,
            "circles": self.circles,
            "goal": self.goal,
        }


def _pad(items: Sequence[np.ndarray], width: int) -> np.ndarray:
    n = max((len(x) for x in items), default=0)
    out = np.full((len(items), max(n, 1), width), np.nan, dtype=np.float32)
    for i, x in enumerate(items):
        out[i, : len(x)] = x
    return out


def save(
    path: str | Path, parts: Sequence[Mapping[str, Any]], records: Sequence[Mapping[str, Any]], stride: int, dt: float
) -> Path:
    """Concatenate recorder ``arrays()`` of the batches (in run order) and write ``path`` (.npz)."""
    t_max = max(p["robot"].shape[1] for p in parts)
    tp_max = max(p["peds"].shape[1] for p in parts)
    p_max = max(max(p["peds"].shape[2] for p in parts), 1)
    robot = np.concatenate(
        [np.pad(p["robot"], ((0, 0), (0, t_max - p["robot"].shape[1]), (0, 0)), constant_values=np.nan) for p in parts]
    )
    peds = np.concatenate(
        [
            np.pad(
                p["peds"],
                ((0, 0), (0, tp_max - p["peds"].shape[1]), (0, p_max - p["peds"].shape[2]), (0, 0)),
                constant_values=np.nan,
            )
            for p in parts
        ]
    ).astype(np.float16)
    segments = _pad([s for p in parts for s in p["segments"]], 4)
    circles = _pad([c for p in parts for c in p["circles"]], 3)
    goal = np.concatenate([p["goal"] for p in parts])
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp.npz")
    np.savez_compressed(
        tmp,
        robot=robot,
        peds=peds,
        segments=segments,
        circles=circles,
        goal=goal,
        task=np.array([int(r["task"]) for r in records]),
        density=np.array([str(r["density"]) for r in records]),
        outcome=np.array([str(r["outcome"]) for r in records]),
        stride=np.array(int(stride)),
        dt=np.array(float(dt)),
    )
    tmp.replace(path)
    return path
