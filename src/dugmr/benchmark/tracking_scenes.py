"""Scripted pedestrian situations for the tracker: stops, groups, crowds, occlusion, sharp turns.

The procedural worlds' social-force pedestrians (:mod:`dugmr.benchmark.tracking`) rarely stop, walk in
groups, crowd or turn sharply; real people do all of these. Each scene here scripts them directly as
kinematic trajectories of circles of the simulator's pedestrian radius (0.20-0.28 m), scanned with the
simulator's ray caster (:func:`dugmr.sim.geometry.raycast_torch`) and its LiDAR noise model (Gaussian range
noise of a per-episode std in 0.005-0.02 m, per-episode dropout probability in 0-0.03, returns outside
``[range_min, range_max]`` invalid). No walls; every scene holds 2-3 pieces of round furniture
(radius 0.15-0.40 m, the simulator's obstacle sizes), which must never become a reported track. Real
people walk 0.5-1.8 m/s; so do these.

Scenes (each scored as its own row):

* ``walk``: 6 people walking straight at 0.5-1.8 m/s with slow heading drift (the control scene);
* ``stop_go``: 6 people who walk 2-5 s, decelerate (1.5 m/s^2), stand 1.5-5 s, and walk on in a new
  direction;
* ``groups``: 2-3 groups of 2-4 people walking abreast or in a block, 0.40-0.60 m centre to centre
  (bodies touching or, as in a replay of recorded walkers, overlapping by up to 0.16 m);
* ``crowd``: bidirectional lanes of people around the robot, 20-60 of them in view;
* ``occlusion``: people who cross behind pillars (radius 0.3-0.6 m) or behind each other and reappear;
* ``turns``: 6 people who walk 1-3 s straight, then turn 45-180 deg at 60-200 deg/s.

Condition rows pool every scene by the state of the pedestrian at the step, as the held-out real-walking
check does: standing or slower than 0.2 m/s, nearest neighbour closer than 0.6 m, more than 16 people in
view, the first second after reappearing (visible again after >= 0.3 s unseen), turning 30-90 and more than
90 deg/s, hit by only 3-5 beams, 6-8 m away.

The robot stands at the origin; in half the environments it turns in place at 0.1-0.5 rad/s. People who
leave the 9 m disc reappear on its rim walking inwards (a new identity for the ID-switch count).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from dugmr.perception.config import TrackerConfig, tracker_config
from dugmr.perception.transform import TrackerCore
from dugmr.sim import geometry

SCENES: tuple[str, ...] = ("walk", "stop_go", "groups", "crowd", "occlusion", "turns")
CONDITIONS: tuple[str, ...] = (
    "standing (< 0.2 m/s)", "neighbour < 0.6 m", "> 16 in view", "first 1 s after reappearing",
    "turning 30-90 deg/s", "turning > 90 deg/s", "3-5 beams", "6-8 m",
)
DT = 0.1
NUM_BEAMS = 360
RANGE_MIN, RANGE_MAX = 0.16, 8.0  # m, the simulator's LiDAR
RADIUS = (0.20, 0.28)  # m, the simulator's pedestrian radii
SPEED = (0.5, 1.8)  # m/s, real walking
RESPAWN_R = 9.0  # m


@dataclass
class Scene:
    """One batch of scripted episodes: pedestrians and furniture over T steps for B environments."""

    pos: np.ndarray  # [T, B, P, 2] world frame
    radius: np.ndarray  # [B, P]
    new_id: np.ndarray  # [T, B, P] bool: the pedestrian of this slot is a new person from this step on
    furniture: np.ndarray  # [B, F, 3] static circles (x, y, r)
    yaw_rate: np.ndarray  # [B] robot turn rate (rad/s); the robot stays at the origin
    mask: np.ndarray | None = None  # [T, B, P] bool, the slot holds a person (all when None)

    @property
    def steps(self) -> int:
        return self.pos.shape[0]


def _respawn(rng: np.random.Generator, p: np.ndarray, th: np.ndarray, flag: np.ndarray) -> None:
    """People beyond RESPAWN_R walking outwards reappear on its rim walking inwards (in place)."""
    out = (np.linalg.norm(p, axis=-1) > RESPAWN_R) & ((p[..., 0] * np.cos(th) + p[..., 1] * np.sin(th)) > 0)
    if not out.any():
        return
    n = int(out.sum())
    a = rng.uniform(-math.pi, math.pi, n)
    p[out] = (RESPAWN_R - 0.3) * np.stack([np.cos(a), np.sin(a)], -1)
    th[out] = a + math.pi + rng.uniform(-0.6, 0.6, n)
    flag[out] = True


def _walkers(rng: np.random.Generator, b: int, n: int, steps: int, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Positions [T, B, n, 2] and new-identity flags of ``n`` people per env walking by ``kind``'s script."""
    p = rng.uniform(-6.0, 6.0, (b, n, 2))
    th = rng.uniform(-math.pi, math.pi, (b, n))
    vmax = rng.uniform(*SPEED, (b, n)) if kind != "turns" else rng.uniform(0.5, 1.5, (b, n))
    v = vmax.copy()
    w = np.zeros((b, n))
    # Phase timers: stop_go walks / stands, turns goes straight / turns.
    left = rng.uniform(1.0, 5.0, (b, n))
    phase = np.zeros((b, n), dtype=np.int64)  # 0 walk / straight, 1 stand / turn
    turn_left = np.zeros((b, n))
    pos = np.empty((steps, b, n, 2))
    flag = np.zeros((steps, b, n), dtype=bool)
    for t in range(steps):
        pos[t] = p
        if kind == "stop_go":
            left -= DT
            switch = left <= 0
            to_stand = switch & (phase == 0)
            to_walk = switch & (phase == 1)
            phase[to_stand], phase[to_walk] = 1, 0
            left[to_stand] = rng.uniform(1.5, 5.0, int(to_stand.sum()))
            left[to_walk] = rng.uniform(2.0, 5.0, int(to_walk.sum()))
            th[to_walk] += rng.uniform(-math.pi / 2, math.pi / 2, int(to_walk.sum()))
            target = np.where(phase == 0, vmax, 0.0)
            v = v + np.clip(target - v, -1.5 * DT, 1.5 * DT)  # 1.5 m/s^2, a brisk stop or start
            w = rng.normal(0.0, math.radians(5.0), (b, n))
        elif kind == "turns":
            left -= DT
            start = (left <= 0) & (phase == 0)
            ns = int(start.sum())
            if ns:
                phase[start] = 1
                rate = np.radians(rng.uniform(60.0, 200.0, ns)) * rng.choice([-1.0, 1.0], ns)
                w[start] = rate
                turn_left[start] = np.radians(rng.uniform(45.0, 180.0, ns)) / np.abs(rate)
            turning = phase == 1
            turn_left[turning] -= DT
            done = turning & (turn_left <= 0)
            phase[done], w[done] = 0, 0.0
            left[done] = rng.uniform(1.0, 3.0, int(done.sum()))
        else:  # walk: slow heading drift
            w = rng.normal(0.0, math.radians(5.0), (b, n))
        p = p + (v * DT)[..., None] * np.stack([np.cos(th), np.sin(th)], -1)
        th = th + w * DT
        if t + 1 < steps:
            _respawn(rng, p, th, flag[t + 1])
    return pos, flag


def _furniture(rng: np.random.Generator, b: int) -> np.ndarray:
    f = rng.integers(2, 4)
    a = rng.uniform(-math.pi, math.pi, (b, f))
    d = rng.uniform(1.5, 6.5, (b, f))
    return np.stack([d * np.cos(a), d * np.sin(a), rng.uniform(0.15, 0.40, (b, f))], -1)


def _groups(rng: np.random.Generator, b: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    ng = 3
    sizes = rng.integers(2, 5, ng)
    centre, cflag = _walkers(rng, b, ng, steps, "walk")
    # Group heading from the centre's motion (smoothed by its script), members at fixed offsets.
    d = np.diff(centre, axis=0, append=centre[-1:] + (centre[-1:] - centre[-2:-1]))
    head = np.arctan2(d[..., 1], d[..., 0])  # [T, B, ng]
    offs, owner = [], []
    for g, k in enumerate(sizes):
        s = rng.uniform(0.40, 0.60, b)  # centre to centre, per env
        if k == 4 and rng.random() < 0.5:  # a 2 x 2 block
            o = np.array([[-0.5, -0.5], [-0.5, 0.5], [0.5, -0.5], [0.5, 0.5]])
        elif k == 3 and rng.random() < 0.5:  # a triangle, one ahead
            o = np.array([[0.0, -0.5], [0.0, 0.5], [math.sqrt(3) / 2, 0.0]])
        else:  # abreast
            o = np.stack([np.zeros(k), np.arange(k) - (k - 1) / 2], -1)
        for row in o:
            offs.append(row[None, :] * s[:, None])  # [B, 2]
            owner.append(g)
    offs_a = np.stack(offs, 1)  # [B, P, 2]
    own = np.array(owner)
    c, s_ = np.cos(head[..., own]), np.sin(head[..., own])  # [T, B, P]
    sway = 0.01 * np.sin(2 * math.pi * 1.0 * np.arange(steps) * DT)[:, None, None]  # gait sway
    ox, oy = offs_a[None, ..., 0], offs_a[None, ..., 1] + sway
    pos = centre[..., own, :] + np.stack([c * ox - s_ * oy, s_ * ox + c * oy], -1)
    return pos, cflag[..., own]


def _crowd(rng: np.random.Generator, b: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Bidirectional lanes across the robot's view; each lane at one speed, wrapping at |x| = 9 m."""
    lanes = []
    y = 0.6
    while y < 6.5:
        lanes += [y, -y]
        y += rng.uniform(0.8, 1.2)
    per = []  # (lane y, x0, speed)
    for ly in lanes:
        v = rng.uniform(0.6, 1.5) * rng.choice([-1.0, 1.0])
        x = -9.0 + rng.uniform(0, 1.5)
        while x < 9.0:
            per.append((ly, x, v))
            x += rng.uniform(1.0, 3.0)
    arr = np.array(per)  # [P, 3]
    rot = rng.uniform(-math.pi, math.pi, b)
    t = np.arange(steps)[:, None] * DT
    x = arr[None, :, 1] + arr[None, :, 2] * t  # [T, P]
    xw = (x + 9.0) % 18.0 - 9.0
    wrap = np.zeros_like(xw, dtype=bool)
    wrap[1:] = np.abs(xw[1:] - xw[:-1]) > 9.0
    sway = 0.01 * np.sin(2 * math.pi * 0.9 * t + arr[None, :, 1])
    yl = arr[None, :, 0] + sway
    c, s = np.cos(rot)[None, :, None], np.sin(rot)[None, :, None]  # [1, B, 1]
    pos = np.stack([c * xw[:, None] - s * yl[:, None], s * xw[:, None] + c * yl[:, None]], -1)
    return pos, np.broadcast_to(wrap[:, None], pos.shape[:3]).copy()


def _occlusion(rng: np.random.Generator, b: int, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pillars 1.5-4 m away; people cross behind them (and behind each other) at 1-3 m behind."""
    npil, ncross = 3, 8
    pa = rng.uniform(-math.pi, math.pi, (b, npil))
    pd = rng.uniform(1.5, 4.0, (b, npil))
    pillars = np.stack([pd * np.cos(pa), pd * np.sin(pa), rng.uniform(0.3, 0.6, (b, npil))], -1)
    k = rng.integers(0, npil, (b, ncross))
    a = np.take_along_axis(pa, k, 1) + rng.normal(0, 0.05, (b, ncross))
    d = np.take_along_axis(pd, k, 1) + rng.uniform(1.0, 3.0, (b, ncross))
    v = rng.uniform(*SPEED, (b, ncross))
    tc = rng.uniform(1.0, 0.8 * steps * DT, (b, ncross))  # when each one passes behind its pillar
    sgn = rng.choice([-1.0, 1.0], (b, ncross))
    th = a + sgn * math.pi / 2 + rng.normal(0, 0.3, (b, ncross))
    t = np.arange(steps)[:, None, None] * DT
    cx, cy = d * np.cos(a), d * np.sin(a)
    u = (t - tc) * v
    pos = np.stack([cx + u * np.cos(th), cy + u * np.sin(th)], -1)  # [T, B, n, 2]
    others, oflag = _walkers(rng, b, 3, steps, "walk")
    return np.concatenate([pos, others], 2), np.concatenate([np.zeros(pos.shape[:3], bool), oflag], 2), pillars


def make_scene(name: str, num_envs: int, steps: int, seed: int) -> Scene:
    """The scripted episode batch of scene ``name`` (one of :data:`SCENES`)."""
    if name not in SCENES:
        raise ValueError(f"scene={name!r} must be one of {', '.join(SCENES)}")
    rng = np.random.default_rng(seed)
    b = num_envs
    furn = _furniture(rng, b)
    if name in ("walk", "stop_go", "turns"):
        pos, flag = _walkers(rng, b, 6, steps, name)
    elif name == "groups":
        pos, flag = _groups(rng, b, steps)
    elif name == "crowd":
        pos, flag = _crowd(rng, b, steps)
    else:
        pos, flag, pillars = _occlusion(rng, b, steps)
        furn = np.concatenate([furn, pillars], 1)
    # Furniture sits where nobody walks through it at the start (overlap makes no physical sense).
    radius = rng.uniform(*RADIUS, pos.shape[1:3])
    yaw_rate = np.where(rng.random(b) < 0.5, 0.0, rng.uniform(0.1, 0.5, b) * rng.choice([-1.0, 1.0], b))
    return Scene(pos=pos, radius=radius, new_id=flag, furniture=furn, yaw_rate=yaw_rate)


def truth_velocity(pos: np.ndarray) -> np.ndarray:
    """[T, B, P, 2] velocity by central differences (one-sided at the ends)."""
    return np.gradient(pos, DT, axis=0)


def turn_rate(vel: np.ndarray) -> np.ndarray:
    """[T, B, P] |heading rate| (rad/s), 0 where slower than 0.3 m/s (heading undefined)."""
    head = np.unwrap(np.arctan2(vel[..., 1], vel[..., 0]), axis=0)
    w = np.abs(np.gradient(head, DT, axis=0))
    return np.where(np.linalg.norm(vel, axis=-1) > 0.3, w, 0.0)


def _scan(pose: torch.Tensor, peds: torch.Tensor, furn: torch.Tensor, noise: torch.Tensor, drop: torch.Tensor,
          gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Noisy scan [B, R] (float32) and the noise-free first-hit object index [B, R] (-1 none, >= P furniture)."""
    b = pose.shape[0]
    circles = torch.cat([peds, furn], 1)  # [B, N, 3]
    angles = geometry.beam_angles(pose[:, 2], NUM_BEAMS)
    no_seg = torch.zeros(b, 0, 4, dtype=torch.float64)
    ranges = geometry.raycast_torch(
        pose[:, :2], angles, no_seg, torch.zeros(b, 0, dtype=torch.bool), circles,
        torch.ones(circles.shape[:2], dtype=torch.bool), RANGE_MAX,
    )
    # Which circle each beam hits: the one whose own ray distance equals the scene's.
    dx, dy = torch.cos(angles)[..., None], torch.sin(angles)[..., None]  # [B, R, 1]
    cx, cy = (circles[..., 0] - pose[:, None, 0])[:, None], (circles[..., 1] - pose[:, None, 1])[:, None]
    proj = dx * cx + dy * cy
    disc = circles[..., 2][:, None] ** 2 - (cx * cx + cy * cy - proj * proj)
    tt = proj - torch.sqrt(disc.clamp_min(0))
    tt = torch.where((disc >= 0) & (tt >= 0), tt, torch.full_like(tt, math.inf))
    dist, idx = tt.min(dim=-1)
    hit = torch.where(torch.isfinite(ranges) & ((dist - ranges).abs() < 1e-6), idx, torch.full_like(idx, -1))
    noisy = ranges + torch.randn(ranges.shape, generator=gen, dtype=torch.float64) * noise[:, None]
    bad = (torch.rand(ranges.shape, generator=gen, dtype=torch.float64) < drop[:, None]) | ~torch.isfinite(ranges)
    bad = bad | (noisy < RANGE_MIN) | (noisy > RANGE_MAX)
    return torch.where(bad, torch.full_like(noisy, math.inf), noisy).to(torch.float32), hit


@dataclass
class RowTally:
    """Running sums of one row (a scene or a condition)."""

    visible: int = 0
    matched: int = 0
    reported: int = 0
    matched_tracks: int = 0
    pos_se: float = 0.0
    vel_se: float = 0.0
    vel_n: int = 0
    nees_pos: list[float] = field(default_factory=list)
    nees_vel: list[float] = field(default_factory=list)
    switches: int = 0
    furniture_tracks: int = 0

    def summary(self) -> dict[str, float]:
        def ratio(a: float, b: float) -> float:
            return float(a / b) if b else float("nan")

        npos, nvel = np.asarray(self.nees_pos), np.asarray(self.nees_vel)
        return {
            "recall": ratio(self.matched, self.visible),
            "precision": ratio(self.matched_tracks, self.reported),
            "pos_rmse": math.sqrt(ratio(self.pos_se, self.matched)),
            "vel_rmse_age_gt_1s": math.sqrt(ratio(self.vel_se, self.vel_n)),
            "nees_pos_mean": float(npos.mean()) if npos.size else float("nan"),
            "nees_vel_mean_age_gt_1s": float(nvel.mean()) if nvel.size else float("nan"),
            "id_switches_per_100_ped_s": ratio(100 * self.switches, self.visible * DT),
            "furniture_track_steps": float(self.furniture_tracks),
            "pedestrian_seconds_visible": self.visible * DT,
        }


def _add(t: RowTally, sel: np.ndarray, m: dict[str, np.ndarray]) -> None:
    """Add the visible pedestrian-steps ``sel`` [B, P] of one step's per-pedestrian results ``m``."""
    t.visible += int(sel.sum())
    ok = sel & m["matched"]
    t.matched += int(ok.sum())
    t.pos_se += float(m["ep2"][ok].sum())
    t.nees_pos.extend(m["nees_pos"][ok].tolist())
    old = ok & m["old"]
    t.vel_se += float(m["ev2"][old].sum())
    t.vel_n += int(old.sum())
    t.nees_vel.extend(m["nees_vel"][old].tolist())
    t.switches += int((sel & m["switch"]).sum())


def score_scene(scene: Scene, cfg: TrackerConfig, seed: int, gate: float = 0.5, min_beams: int = 3,
                min_age_vel: float = 1.0) -> tuple[RowTally, dict[str, RowTally]]:
    """Run one tracker over ``scene`` and tally the scene row and the condition rows."""
    from scipy.optimize import linear_sum_assignment  # scipy: an optional (dev) dependency, needed only here

    gen = torch.Generator().manual_seed(seed)
    tsteps, b, p = scene.pos.shape[:3]
    core = TrackerCore(cfg)
    vel = truth_velocity(scene.pos)
    # A teleport (respawn, lane wrap) is no velocity: take the neighbouring step's.
    jump = np.linalg.norm(vel, axis=-1) > 3.0
    vel[jump] = 0.0
    omega = turn_rate(vel)
    u = torch.rand(b, 2, generator=gen, dtype=torch.float64)
    noise, drop = 0.005 + 0.015 * u[:, 0], 0.03 * u[:, 1]
    furn = torch.from_numpy(scene.furniture)
    radius = torch.from_numpy(scene.radius)
    last_id = np.full((b, p), -1, dtype=np.int64)
    last_seen = np.full((b, p), -(10**6), dtype=np.int64)
    reappear_until = np.full((b, p), -1, dtype=np.int64)
    row = RowTally()
    cond = {c: RowTally() for c in CONDITIONS}
    for t in range(tsteps):
        yaw = scene.yaw_rate * t * DT
        pose = torch.from_numpy(np.stack([np.zeros(b), np.zeros(b), yaw], -1))
        pp = torch.from_numpy(scene.pos[t])
        peds = torch.cat([pp, radius[..., None]], -1)
        scan, hit = _scan(pose, peds, furn, noise, drop, gen)
        odom = torch.cat([pose, torch.zeros(b, 2, dtype=torch.float64)], -1).to(torch.float32)
        out = core.step(scan, odom)
        hit_np = hit.numpy()
        beams = np.stack([(hit_np == j).sum(1) for j in range(p)], 1) if p else np.zeros((b, 0), int)
        vis = beams >= min_beams
        last_id[scene.new_id[t]] = -1
        last_seen[scene.new_id[t]] = -(10**6)
        # reappearing: visible again after >= 3 unseen steps, having been seen before
        back = vis & (t - last_seen >= 4) & (last_seen > -(10**6))
        reappear_until[back] = t + 10
        last_seen[vis] = t
        # Truth in the robot frame.
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        gp = np.stack([c * scene.pos[t, ..., 0] + s * scene.pos[t, ..., 1],
                       -s * scene.pos[t, ..., 0] + c * scene.pos[t, ..., 1]], -1)
        gv = np.stack([c * vel[t, ..., 0] + s * vel[t, ..., 1], -s * vel[t, ..., 0] + c * vel[t, ..., 1]], -1)
        fx = scene.furniture[..., 0] * c + scene.furniture[..., 1] * s
        fy = -scene.furniture[..., 0] * s + scene.furniture[..., 1] * c
        valid = out["valid"].numpy()
        mean = out["mean"].to(torch.float64).numpy()
        cov = out["cov"].to(torch.float64).numpy()
        age = out["age"].numpy()
        tid = out["id"].numpy()
        res = {k: np.zeros((b, p), dtype=bool) for k in ("matched", "old", "switch")}
        res.update({k: np.zeros((b, p)) for k in ("ep2", "ev2", "nees_pos", "nees_vel")})
        row.reported += int(valid.sum())
        for e in range(b):
            ti = np.flatnonzero(valid[e])
            if ti.size == 0:
                continue
            dfu = np.hypot(mean[e, ti, None, 0] - fx[e][None], mean[e, ti, None, 1] - fy[e][None])
            d = np.linalg.norm(mean[e, ti, None, :2] - gp[e][None], axis=-1)  # [T, P]
            rows, cols = linear_sum_assignment(np.where(d <= gate, d, 1e6))
            on_ped = np.zeros(ti.size, dtype=bool)
            for r_, c_ in zip(rows, cols, strict=True):
                if d[r_, c_] > gate:
                    continue
                on_ped[r_] = True
                row.matched_tracks += 1
                if not vis[e, c_]:
                    continue
                m_ = ti[r_]
                ep = mean[e, m_, :2] - gp[e, c_]
                ev = mean[e, m_, 2:] - gv[e, c_]
                res["matched"][e, c_] = True
                res["ep2"][e, c_] = ep @ ep
                res["ev2"][e, c_] = ev @ ev
                res["nees_pos"][e, c_] = ep @ np.linalg.solve(cov[e, m_, :2, :2], ep)
                res["nees_vel"][e, c_] = ev @ np.linalg.solve(cov[e, m_, 2:, 2:], ev)
                res["old"][e, c_] = age[e, m_] > min_age_vel
                res["switch"][e, c_] = last_id[e, c_] >= 0 and last_id[e, c_] != tid[e, m_]
                last_id[e, c_] = tid[e, m_]
            row.furniture_tracks += int((~on_ped & (dfu.min(1) < gate if dfu.size else False)).sum())
        _add(row, vis, res)
        speed = np.linalg.norm(vel[t], axis=-1)
        dpp = np.linalg.norm(scene.pos[t][:, :, None] - scene.pos[t][:, None], axis=-1)
        dpp[:, np.arange(p), np.arange(p)] = np.inf
        rng_ = np.linalg.norm(scene.pos[t], axis=-1)
        n_vis = vis.sum(1, keepdims=True)
        masks = {
            "standing (< 0.2 m/s)": speed < 0.2,
            "neighbour < 0.6 m": dpp.min(-1) < 0.6 if p > 1 else np.zeros((b, p), bool),
            "> 16 in view": np.broadcast_to(n_vis > 16, (b, p)),
            "first 1 s after reappearing": reappear_until >= t,
            "turning 30-90 deg/s": (omega[t] >= math.radians(30)) & (omega[t] < math.radians(90)),
            "turning > 90 deg/s": omega[t] >= math.radians(90),
            "3-5 beams": (beams >= 3) & (beams <= 5),
            "6-8 m": (rng_ >= 6.0) & (rng_ <= 8.0),
        }
        for name, mk in masks.items():
            _add(cond[name], vis & mk, res)
    return row, cond


def _merge(a: RowTally, other: RowTally) -> RowTally:
    out = RowTally()
    for f in out.__dataclass_fields__:
        setattr(out, f, getattr(a, f) + getattr(other, f))
    return out


def evaluate_scenes(
    scenes: Sequence[str] = SCENES,
    num_envs: int = 8,
    steps: int = 300,
    seed: int = 0,
    configs: Mapping[str, TrackerConfig | Mapping[str, Any] | None] | None = None,
) -> dict[str, Any]:
    """Score each tracker configuration on every scene (the same scripted episodes and noise for all).

    Returns:
        ``{name: {"scenes": {scene: summary}, "conditions": {condition: summary}, "pooled": summary,
        "wall_s": s}}``.
    """
    configs = dict(configs or {"default": None})
    out: dict[str, Any] = {}
    for name, c in configs.items():
        cfg = tracker_config(c)
        t0 = time.perf_counter()
        pooled = RowTally()
        conds = {k: RowTally() for k in CONDITIONS}
        rows = {}
        for i, sc in enumerate(scenes):
            scene = make_scene(sc, num_envs, steps, seed + 1000 * i)
            row, cond = score_scene(scene, cfg, seed + 1000 * i + 1)
            rows[sc] = row.summary()
            pooled = _merge(pooled, row)
            for k in CONDITIONS:
                conds[k] = _merge(conds[k], cond[k])
        out[name] = {
            "scenes": rows,
            "conditions": {k: v.summary() for k, v in conds.items()},
            "pooled": pooled.summary(),
            "wall_s": time.perf_counter() - t0,
        }
    return out
