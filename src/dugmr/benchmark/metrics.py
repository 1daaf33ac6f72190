"""Per-episode benchmark metrics, accumulated over a batch of environments, and their summary.

One episode per environment slot: :class:`EpisodeMetrics` follows every slot from its reset to its first
terminal step (success, collision or timeout) and ignores what the slot does afterwards (it idles until the
whole batch is done). Metrics may read ``truth/*`` and ``clearance``; controllers never see them.

Per episode: outcome, steps and time, path length (sum of the robot's displacements), mean executed linear
velocity (odometry ``v``, the paper's speed), minimum surface clearance (robot surface to the nearest wall,
furnishing or pedestrian), and recovery activations / steps when the controller exposes its switch state.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase

OUTCOMES = ("success", "collision", "timeout")
_RUNNING = -1


class EpisodeMetrics:
    """Accumulate metrics of ``b`` episodes, one per env slot, from the reset output ``td0`` onwards."""

    def __init__(self, td0: TensorDictBase, dt: float) -> None:
        b = int(td0.batch_size[0])
        self.b, self.dt = b, float(dt)
        self.outcome = torch.full((b,), _RUNNING, dtype=torch.long)
        self.steps = torch.zeros(b, dtype=torch.long)
        self.path = torch.zeros(b, dtype=torch.float64)
        self.v_sum = torch.zeros(b, dtype=torch.float64)
        self.min_clearance = td0.get("clearance").reshape(b).to(torch.float64).clone()
        self._pose = td0.get(("truth", "robot_pose"))[:, :2].to(torch.float64).clone()
        self.recovery_steps: torch.Tensor | None = None
        self.recovery_activations: torch.Tensor | None = None
        self._recovery_prev = torch.zeros(b, dtype=torch.bool)

    @property
    def running(self) -> torch.Tensor:
        return self.outcome == _RUNNING

    @property
    def all_done(self) -> bool:
        return not bool(self.running.any())

    def update(self, nxt: TensorDictBase, recovery: torch.Tensor | None = None) -> torch.Tensor:
        """Add one step (``nxt`` = the step's ``("next", ...)`` TensorDict); returns the slots that ended now."""
        b = self.b
        running = self.running
        pose = nxt.get(("truth", "robot_pose"))[:, :2].to(torch.float64)
        step_len = torch.linalg.vector_norm(pose - self._pose, dim=-1)
        self._pose = pose.clone()
        self.path += torch.where(running, step_len, torch.zeros_like(step_len))
        v = nxt.get("odom")[:, 3].to(torch.float64)
        self.v_sum += torch.where(running, v, torch.zeros_like(v))
        self.steps += running.long()
        clr = nxt.get("clearance").reshape(b).to(torch.float64)
        self.min_clearance = torch.where(running, torch.minimum(self.min_clearance, clr), self.min_clearance)
        if recovery is not None:
            active = recovery.reshape(b).to(torch.bool).cpu()
            if self.recovery_steps is None:
                self.recovery_steps = torch.zeros(b, dtype=torch.long)
                self.recovery_activations = torch.zeros(b, dtype=torch.long)
            self.recovery_steps += (running & active).long()
            self.recovery_activations += (running & active & ~self._recovery_prev).long()  # type: ignore[operator]
            self._recovery_prev = active
        s, c, t = (nxt.get(k).reshape(b).cpu() for k in OUTCOMES)
        done = nxt.get("done").reshape(b).cpu() | s | c | t
        new = running & done
        code = torch.where(s, 0, torch.where(c, 1, 2))  # done without success or collision: timeout
        self.outcome = torch.where(new, code, self.outcome)
        return new

    def finish(self) -> None:
        """Slots still running (the loop's step cap) count as timeouts."""
        self.outcome = torch.where(self.running, 2, self.outcome)

    def records(self, extra: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
        """One JSON-ready record per slot; ``extra[i]`` (task id, density, seed, ...) goes first."""
        out = []
        for i in range(self.b):
            n = int(self.steps[i])
            rec: dict[str, Any] = dict(extra[i])
            rec.update(
                outcome=OUTCOMES[int(self.outcome[i])] if int(self.outcome[i]) >= 0 else "running",
                steps=n,
                time_s=round(n * self.dt, 3),
                path_length_m=round(float(self.path[i]), 4),
                mean_speed_mps=round(float(self.v_sum[i]) / n, 5) if n else 0.0,
                min_clearance_m=round(float(self.min_clearance[i]), 4),
                recovery_activations=None if self.recovery_activations is None else int(self.recovery_activations[i]),
                recovery_steps=None if self.recovery_steps is None else int(self.recovery_steps[i]),
            )
            out.append(rec)
        return out


def _mean(xs: list[float]) -> float | None:
    return sum(xs) / len(xs) if xs else None


def _rates(records: list[Mapping[str, Any]]) -> dict[str, Any]:
    n = len(records)
    count = {k: sum(r["outcome"] == k for r in records) for k in OUTCOMES}
    succ = [r for r in records if r["outcome"] == "success"]
    out: dict[str, Any] = {
        "episodes": n,
        "success": count["success"],
        "collision": count["collision"],
        "timeout": count["timeout"],
        "success_rate": count["success"] / n if n else None,
        "collision_rate": count["collision"] / n if n else None,
        "timeout_rate": count["timeout"] / n if n else None,
        "mean_success_speed": _mean([float(r["mean_speed_mps"]) for r in succ]),
        "mean_success_time": _mean([float(r["time_s"]) for r in succ]),
        "mean_success_path_length": _mean([float(r["path_length_m"]) for r in succ]),
        "mean_min_clearance": _mean(
            [float(r["min_clearance_m"]) for r in records if math.isfinite(r["min_clearance_m"])]
        ),
    }
    if any(r.get("recovery_activations") is not None for r in records):
        out["mean_recovery_activations"] = _mean([float(r["recovery_activations"] or 0) for r in records])
        out["recovery_step_share"] = sum(int(r["recovery_steps"] or 0) for r in records) / max(
            1, sum(int(r["steps"]) for r in records)
        )
    return out


def summarize(records: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """SR / CR / TR (fractions of all episodes), mean successful speed (m/s), overall and per density."""
    records = list(records)
    out = _rates(records)
    densities: list[str] = []
    for r in records:
        if r.get("density") not in densities:
            densities.append(str(r.get("density")))
    out["per_density"] = {str(d): _rates([r for r in records if r.get("density") == d]) for d in densities}
    return out
