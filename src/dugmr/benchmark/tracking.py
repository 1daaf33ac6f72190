"""Tracking quality against simulator ground truth (evaluation only: the tracker itself never sees it).

:func:`evaluate` drives ``TransformedEnv(make_env(B), Tracker(...))`` with one robot-motion mode and scores
every step's confirmed, reported tracks (``("tracks", "valid")``) against the ground-truth pedestrians:

* **visible**: at least ``min_beams`` noise-free LiDAR beams end on the pedestrian (ray cast of the scene
  with all bodies, compared with the ray's distance to that pedestrian), i.e. in line of sight and in range;
* **matching**: per step and environment, a minimum-distance assignment (scipy) between reported tracks and
  all pedestrians, pairs farther than ``gate`` (0.5 m) apart discarded;
* **recall**: matched visible pedestrians / visible pedestrians;
* **precision**: matched tracks / reported tracks (a track on an occluded pedestrian it still follows is a
  true positive; ``precision_visible`` counts only matches with visible pedestrians);
* **RMSE** of position over matched visible pairs, of velocity over those whose track is older than
  ``min_age_vel`` (1 s);
* **NEES**: ``e^T P^-1 e`` of position (2 dof) and velocity (2 dof) over matched visible pairs, the mean
  of which is near 2 for an honest filter; also the fraction inside the 95 % chi^2 bound (5.99);
* **ID switches**: a visible pedestrian matched to a different track id than at its previous match in the
  episode; reported per 100 pedestrian-seconds of visibility.

Robot motion modes: ``scripted`` (pursuit of the planner's local goal: ``dugmr.control.scripted``), ``random``
(uniform random actions held for 5-20 steps) and ``rotate`` (turning in place at a random constant rate).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import Compose, TransformedEnv

from dugmr.control.base import robot_config_of
from dugmr.control.scripted import GoalSeekingController
from dugmr.envs import make_env
from dugmr.perception.config import TrackerConfig, tracker_config
from dugmr.perception.transform import Tracker
from dugmr.sim import geometry

Mode = Literal["scripted", "random", "rotate"]
MODES: tuple[Mode, ...] = ("scripted", "random", "rotate")


@dataclass
class Tally:
    """Running sums of one tracker's scores."""

    visible: int = 0
    matched_visible: int = 0
    reported: int = 0
    matched_tracks: int = 0
    matched_tracks_visible: int = 0
    pos_se: float = 0.0
    pos_n: int = 0
    vel_se: float = 0.0
    vel_n: int = 0
    nees_pos: list[float] = field(default_factory=list)
    nees_vel: list[float] = field(default_factory=list)
    nees_vel_old: list[float] = field(default_factory=list)
    id_switches: int = 0
    steps: int = 0

    def merge(self, other: Tally) -> Tally:
        """The tally of both runs together."""
        out = Tally()
        for f in fields(Tally):
            setattr(out, f.name, getattr(self, f.name) + getattr(other, f.name))
        return out

    def summary(self, dt: float) -> dict[str, float]:
        def ratio(a: float, b: float) -> float:
            return float(a / b) if b else float("nan")

        npos = np.asarray(self.nees_pos)
        nvel = np.asarray(self.nees_vel)
        nvo = np.asarray(self.nees_vel_old)
        ped_s = self.visible * dt
        return {
            "recall": ratio(self.matched_visible, self.visible),
            "precision": ratio(self.matched_tracks, self.reported),
            "precision_visible": ratio(self.matched_tracks_visible, self.reported),
            "pos_rmse": math.sqrt(ratio(self.pos_se, self.pos_n)),
            "vel_rmse_age_gt_1s": math.sqrt(ratio(self.vel_se, self.vel_n)),
            "nees_pos_mean": float(npos.mean()) if npos.size else float("nan"),
            "nees_pos_median": float(np.median(npos)) if npos.size else float("nan"),
            "nees_pos_in_95": float((npos <= 5.991).mean()) if npos.size else float("nan"),
            "nees_vel_mean": float(nvel.mean()) if nvel.size else float("nan"),
            "nees_vel_mean_age_gt_1s": float(nvo.mean()) if nvo.size else float("nan"),
            "nees_vel_in_95": float((nvel <= 5.991).mean()) if nvel.size else float("nan"),
            "id_switches_per_100_ped_s": ratio(100 * self.id_switches, ped_s),
            "pedestrian_seconds_visible": ped_s,
            "visible_pedestrian_steps": self.visible,
            "reported_track_steps": self.reported,
            "steps": self.steps,
        }


def visibility(
    truth: TensorDictBase, geo: Mapping[str, torch.Tensor], num_beams: int, range_max: float, min_beams: int = 3
) -> tuple[torch.Tensor, torch.Tensor]:
    """Beams [B, P] that end on each pedestrian (noise-free), and the visible mask [B, P] (>= ``min_beams``)."""
    pose = truth["robot_pose"].to(torch.float64)
    ped = torch.cat([truth["ped_pos"], truth["ped_radius"][..., None]], dim=-1).to(torch.float64)
    circles = torch.cat([geo["circles"].to(torch.float64), ped], dim=1)
    circ_mask = torch.cat([geo["circ_mask"], truth["ped_mask"]], dim=1)
    angles = geometry.beam_angles(pose[:, 2], num_beams)  # [B, R]
    segs = geo["segments"].to(torch.float64)
    full = geometry.raycast_torch(pose[:, :2], angles, segs, geo["seg_mask"], circles, circ_mask, range_max)
    # Distance along each beam to each pedestrian alone.
    p = ped.shape[1]
    no_segs = segs[:, :0]
    no_mask = geo["seg_mask"][:, :0]
    own = torch.stack(
        [
            geometry.raycast_torch(
                pose[:, :2], angles, no_segs, no_mask, ped[:, j : j + 1], truth["ped_mask"][:, j : j + 1], range_max
            )
            for j in range(p)
        ],
        dim=1,
    )  # [B, P, R]
    hit = torch.isfinite(own) & ((own - full[:, None, :]).abs() < 1e-6)
    beams = hit.sum(dim=-1)
    return beams, (beams >= min_beams) & truth["ped_mask"]


def truth_in_robot_frame(truth: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
    """Pedestrian positions and velocities [B, P, 2] in the robot frame (velocity over the ground, rotated)."""
    pose = truth["robot_pose"].to(torch.float64)
    c, s = torch.cos(pose[:, 2])[:, None], torch.sin(pose[:, 2])[:, None]
    d = truth["ped_pos"].to(torch.float64) - pose[:, None, :2]
    v = truth["ped_vel"].to(torch.float64)
    pos = torch.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], dim=-1)
    vel = torch.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], dim=-1)
    return pos, vel


class Scorer:
    """Scores one tracker's outputs step by step (keeps the per-pedestrian last matched id)."""

    def __init__(self, batch: int, peds: int, gate: float = 0.5, min_age_vel: float = 1.0):
        self.tally = Tally()
        self.gate, self.min_age_vel = gate, min_age_vel
        self.last_id = np.full((batch, peds), -1, dtype=np.int64)

    def reset(self, mask: np.ndarray) -> None:
        self.last_id[mask] = -1

    def update(self, tracks: TensorDictBase, gt_pos: torch.Tensor, gt_vel: torch.Tensor, gt_mask: torch.Tensor,
               visible: torch.Tensor) -> None:
        from scipy.optimize import linear_sum_assignment  # scipy: an optional (dev) dependency, needed only here

        t = self.tally
        t.steps += 1
        valid = tracks["valid"].numpy()
        mean = tracks["mean"].to(torch.float64).numpy()
        cov = tracks["cov"].to(torch.float64).numpy()
        age = tracks["age"].numpy()
        tid = tracks["id"].numpy()
        gp, gv = gt_pos.numpy(), gt_vel.numpy()
        gm, vis = gt_mask.numpy(), visible.numpy()
        t.visible += int(vis.sum())
        t.reported += int(valid.sum())
        for b in range(valid.shape[0]):
            ti = np.flatnonzero(valid[b])
            pi = np.flatnonzero(gm[b])
            if ti.size == 0 or pi.size == 0:
                continue
            d = np.linalg.norm(mean[b][ti][:, None, :2] - gp[b][pi][None, :, :], axis=-1)  # [T, P]
            rows, cols = linear_sum_assignment(np.where(d <= self.gate, d, 1e6))
            for r, c in zip(rows, cols, strict=True):
                if d[r, c] > self.gate:
                    continue
                m, p = ti[r], pi[c]
                t.matched_tracks += 1
                if not vis[b, p]:
                    continue
                t.matched_tracks_visible += 1
                t.matched_visible += 1
                ep = mean[b, m, :2] - gp[b, p]
                ev = mean[b, m, 2:] - gv[b, p]
                t.pos_se += float(ep @ ep)
                t.pos_n += 1
                t.nees_pos.append(float(ep @ np.linalg.solve(cov[b, m, :2, :2], ep)))
                nv = float(ev @ np.linalg.solve(cov[b, m, 2:, 2:], ev))
                t.nees_vel.append(nv)
                if age[b, m] > self.min_age_vel:
                    t.vel_se += float(ev @ ev)
                    t.vel_n += 1
                    t.nees_vel_old.append(nv)
                if self.last_id[b, p] >= 0 and self.last_id[b, p] != tid[b, m]:
                    t.id_switches += 1
                self.last_id[b, p] = tid[b, m]


def _actions(
    mode: Mode,
    td: TensorDictBase,
    hold: dict[str, torch.Tensor],
    gen: torch.Generator,
    seeker: GoalSeekingController,
) -> torch.Tensor:
    b = td.batch_size[0]
    if mode == "scripted":
        return seeker.act(td)
    if "left" not in hold:
        hold["left"] = torch.zeros(b, dtype=torch.int64)
        hold["action"] = torch.zeros(b, 2)
    renew = hold["left"] <= 0
    if mode == "random":
        new = torch.rand(b, 2, generator=gen) * 2 - 1
        hold["left"] = torch.where(renew, torch.randint(5, 21, (b,), generator=gen), hold["left"] - 1)
    else:  # rotate: v = 0 (a_v = -1), a constant turn rate per episode
        sign = torch.where(torch.rand(b, generator=gen) < 0.5, -1.0, 1.0)
        w = sign * (0.2 + 0.8 * torch.rand(b, generator=gen))
        new = torch.stack([-torch.ones(b), w], dim=-1)
        hold["left"] = torch.where(renew, torch.full((b,), 10**9), hold["left"] - 1)
    hold["action"] = torch.where(renew[:, None], new, hold["action"])
    return hold["action"]


def evaluate(
    mode: Mode,
    num_envs: int = 16,
    steps: int = 600,
    seed: int = 0,
    configs: Mapping[str, TrackerConfig | Mapping[str, Any] | None] | None = None,
    env_config: Mapping[str, Any] | None = None,
    gate: float = 0.5,
    min_beams: int = 3,
) -> dict[str, Any]:
    """Run ``steps`` batched steps of ``num_envs`` environments in one motion mode and score each tracker.

    Args:
        mode: robot motion (see the module docstring).
        num_envs: B.
        steps: batched steps (episodes end and restart inside, as in training).
        seed: env seed (the action generator uses ``seed + 1``).
        configs: name -> tracker configuration; all trackers see the same rollout (default: one, the
            default configuration, named ``"default"``).
        env_config: simulator configuration overrides.
        gate: matching distance (m).
        min_beams: beams that make a pedestrian visible.

    Returns:
        ``{"mode", "num_envs", "steps", "episodes", "wall_s", "trackers": {name: summary}}``.
    """
    configs = dict(configs or {"default": None})
    cfgs = {name: tracker_config(c) for name, c in configs.items()}
    base = make_env(num_envs, seed=seed, config=dict(env_config or {}))
    transforms = [Tracker(c, out_key=f"tracks_{name}") for name, c in cfgs.items()]
    env = TransformedEnv(base, Compose(*transforms))
    gen = torch.Generator().manual_seed(seed + 1)
    p = base.generator.num_pedestrians
    scorers = {name: Scorer(num_envs, p, gate=gate) for name in cfgs}
    hold: dict[str, torch.Tensor] = {}
    seeker = GoalSeekingController(robot_config_of(base))
    lid = base.cfg.lidar
    t0 = time.perf_counter()
    td = env.reset()
    episodes = 0
    for _ in range(steps):
        ws = base.world_state()
        geo = {k: ws[k].clone() for k in ("segments", "seg_mask", "circles", "circ_mask")}
        td["action"] = _actions(mode, td, hold, gen, seeker)
        out, td = env.step_and_maybe_reset(td)
        nxt = out["next"]
        truth = nxt["truth"]
        _, vis = visibility(truth, geo, lid.num_beams, lid.range_max, min_beams)
        gp, gv = truth_in_robot_frame(truth)
        for name, sc in scorers.items():
            sc.update(nxt[f"tracks_{name}"], gp, gv, truth["ped_mask"], vis)
        done = nxt["done"].reshape(-1).numpy()
        if done.any():
            episodes += int(done.sum())
            for sc in scorers.values():
                sc.reset(done)
            if "left" in hold:  # a new episode draws a new action (and a new turn rate)
                hold["left"][torch.from_numpy(done)] = 0
    dt = base.cfg.dt
    return {
        "mode": mode,
        "num_envs": num_envs,
        "steps": steps,
        "episodes_ended": episodes,
        "wall_s": time.perf_counter() - t0,
        "trackers": {name: sc.tally.summary(dt) for name, sc in scorers.items()},
        "tallies": {name: sc.tally for name, sc in scorers.items()},
        "dt": dt,
    }


def evaluate_all(modes: Sequence[Mode] = MODES, **kwargs: Any) -> dict[str, Any]:
    """:func:`evaluate` for each mode (seed offset per mode) plus each tracker's summary over all modes."""
    seed = int(kwargs.pop("seed", 0))
    runs = [evaluate(m, seed=seed + 100 * i, **kwargs) for i, m in enumerate(modes)]
    pooled = {}
    for name in runs[0]["tallies"]:
        tally = Tally()
        for r in runs:
            tally = tally.merge(r["tallies"][name])
        pooled[name] = tally.summary(runs[0]["dt"])
    return {"runs": runs, "pooled": pooled}

