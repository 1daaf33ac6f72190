"""ORCA (van den Berg, Guy, Lin and Manocha 2011, "Reciprocal n-body collision avoidance") for the robot.

The solver is a batched torch transcription of RVO2's ``Agent::computeNewVelocity`` (RVO2 Library 2.0.x,
``Agent.cc``): one ORCA half-plane per neighbour (cut-off circle, left/right leg, or the already-colliding
case with the time step), then the incremental 2-D linear program ``linearProgram2`` (with
``linearProgram1`` on each violated line) and, when it is infeasible, the 3-D fallback ``linearProgram3``
that minimises the largest violation. Environments are processed together; the loops run over the
constraint lines only (at most ``max_neighbors + num_sectors`` of them).

Agents and obstacles, all in the robot frame:

* **pedestrians**: the Tracker's confirmed, reported (``valid``) tracks; position and velocity are the track
  mean, the radius ``pedestrian_radius`` (the tracker's circle-fit radius 0.24 m, the middle of the
  simulator's 0.20-0.28 m). They are reciprocal agents (each side takes half the avoidance,
  ``responsibility`` 0.5, RVO2) with ``time_horizon``; the ``max_neighbors`` nearest within ``neighbor_dist``.
* **static geometry**: scan points farther than ``pedestrian_radius + explain_margin`` from every such track
  are static discs of radius ``obstacle_radius``. To bound the number of lines the scan is split into
  ``num_sectors`` equal sectors and the nearest unexplained point of each is kept, if it is within RVO2's
  obstacle range ``time_horizon_obst * v_max + radius``. A static disc does not move and does not
  reciprocate: its line takes the full avoidance (responsibility 1), with ``time_horizon_obst``. (RVO2
  models static obstacles as polygons with their own line construction; we have no polygons, only points.)

The robot's radius is ``footprint_radius`` (the env's collision distance, 0.19 m) plus ``safety_margin``.
Its current velocity is (v, 0) in its frame (v of ``prev_command``); its preferred velocity points at the
local goal with speed v_max, scaled down linearly inside ``slowdown_distance`` of the final goal. The new
holonomic velocity (|v_h| <= v_max) is tracked by the unicycle: w = clip(heading_gain * angle(v_h)),
v = |v_h| cos(angle(v_h)) (0 when it points backwards), inside the limits and the one-step acceleration
window. A scan with no valid return stops the robot.

Reference check: ``pyrvo`` (Python bindings of the RVO2 C++ library, on PyPI) is installable here, so
``tests/test_control_orca.py`` compares :func:`orca_velocity` with it on random holonomic scenes of agents
(optional: skipped when ``pyrvo`` is missing; ``pip install -e .[orca-ref]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from dugmr.config import ConfigError, check_range
from dugmr.control import common
from dugmr.control.base import Controller
from dugmr.sim.config import RobotConfig

EPSILON = 1e-5  # RVO_EPSILON


@dataclass
class ORCAConfig:
    """ORCA parameters (sources in ``conf/controller/orca.yaml``)."""

    time_horizon: float = 5.0  # s, against pedestrians (CrowdNav's ORCA baseline)
    time_horizon_obst: float = 5.0  # s, against static geometry (CrowdNav's ORCA baseline)
    neighbor_dist: float = 10.0  # m (CrowdNav's ORCA baseline)
    max_neighbors: int = 10  # (CrowdNav's ORCA baseline, RVO2 examples)
    pedestrian_radius: float = 0.24  # m, the tracker's circle-fit radius
    explain_margin: float = 0.15  # m, a scan point this close to a track's disc belongs to the pedestrian
    obstacle_radius: float = 0.0  # m, radius of a static scan-point disc
    num_sectors: int = 36  # static points kept: the nearest per 10-degree sector
    footprint_radius: float = 0.19  # m; default: the env's collision distance
    safety_margin: float = 0.05  # m, added to the robot's radius (ours)
    heading_gain: float = 2.0  # 1/s, w = gain * heading error of the holonomic velocity (ours)
    slowdown_distance: float = 0.5  # m, preferred speed falls linearly to 0 at the final goal (ours)
    dt: float = 0.1  # s, control step (RVO2's timeStep in the colliding case)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        check_range("orca.time_horizon", self.time_horizon, 0.0, 100.0, lo_open=True)
        check_range("orca.time_horizon_obst", self.time_horizon_obst, 0.0, 100.0, lo_open=True)
        check_range("orca.neighbor_dist", self.neighbor_dist, 0.0, 100.0, lo_open=True)
        if not 0 <= self.max_neighbors <= 256:
            raise ConfigError(f"orca.max_neighbors={self.max_neighbors} is outside the allowed range [0, 256]")
        if not 0 <= self.num_sectors <= 720:
            raise ConfigError(f"orca.num_sectors={self.num_sectors} is outside the allowed range [0, 720]")
        check_range("orca.pedestrian_radius", self.pedestrian_radius, 0.0, 2.0)
        check_range("orca.explain_margin", self.explain_margin, 0.0, 2.0)
        check_range("orca.obstacle_radius", self.obstacle_radius, 0.0, 2.0)
        check_range("orca.footprint_radius", self.footprint_radius, 0.0, 2.0, lo_open=True)
        check_range("orca.safety_margin", self.safety_margin, 0.0, 2.0)
        check_range("orca.heading_gain", self.heading_gain, 0.0, 100.0, lo_open=True)
        check_range("orca.slowdown_distance", self.slowdown_distance, 0.0, 10.0)
        check_range("orca.dt", self.dt, 0.0, 1.0, lo_open=True)


# --- the RVO2 solver, batched over environments ---------------------------------------------------------


def _det(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(-1)


def orca_lines(
    rel_pos: torch.Tensor,
    rel_vel: torch.Tensor,
    combined_radius: torch.Tensor,
    responsibility: torch.Tensor,
    time_horizon: torch.Tensor,
    velocity: torch.Tensor,
    time_step: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """ORCA half-planes (``point``, ``direction``) [B, L, 2] as RVO2's ``Agent::computeNewVelocity``.

    ``rel_pos`` = other - self position, ``rel_vel`` = self - other velocity (both [B, L, 2]);
    ``combined_radius``, ``responsibility`` (0.5 reciprocal, 1 for a static obstacle), ``time_horizon``
    [B, L]; ``velocity`` [B, 2] the agent's current velocity. The feasible side is left of ``direction``.
    """
    rp, rv, R = rel_pos, rel_vel, combined_radius
    dist_sq = _dot(rp, rp)
    r_sq = R * R
    inv_tau = 1.0 / time_horizon
    w = rv - inv_tau[..., None] * rp
    w_len_sq = _dot(w, w)
    dot1 = _dot(w, rp)
    apart = dist_sq > r_sq
    cutoff = apart & (dot1 < 0) & (dot1 * dot1 > r_sq * w_len_sq)
    w_len = torch.sqrt(w_len_sq).clamp(min=1e-12)
    unit_w = w / w_len[..., None]
    dir_c = torch.stack([unit_w[..., 1], -unit_w[..., 0]], dim=-1)
    u_c = (R * inv_tau - w_len)[..., None] * unit_w
    leg = torch.sqrt((dist_sq - r_sq).clamp(min=0.0))
    ds = dist_sq.clamp(min=1e-12)[..., None]
    left = _det(rp, w) > 0
    dir_left = torch.stack([rp[..., 0] * leg - rp[..., 1] * R, rp[..., 0] * R + rp[..., 1] * leg], dim=-1) / ds
    dir_right = -torch.stack([rp[..., 0] * leg + rp[..., 1] * R, -rp[..., 0] * R + rp[..., 1] * leg], dim=-1) / ds
    dir_l = torch.where(left[..., None], dir_left, dir_right)
    u_l = _dot(rv, dir_l)[..., None] * dir_l - rv
    inv_dt = 1.0 / time_step
    w2 = rv - inv_dt * rp
    w2_len = torch.linalg.vector_norm(w2, dim=-1).clamp(min=1e-12)
    unit_w2 = w2 / w2_len[..., None]
    dir_x = torch.stack([unit_w2[..., 1], -unit_w2[..., 0]], dim=-1)
    u_x = (R * inv_dt - w2_len)[..., None] * unit_w2
    direction = torch.where(apart[..., None], torch.where(cutoff[..., None], dir_c, dir_l), dir_x)
    u = torch.where(apart[..., None], torch.where(cutoff[..., None], u_c, u_l), u_x)
    point = velocity[:, None, :] + responsibility[..., None] * u
    return point, direction


def linear_program1(
    point: torch.Tensor,
    direction: torch.Tensor,
    mask: torch.Tensor,
    i: int,
    radius: torch.Tensor,
    opt: torch.Tensor,
    direction_opt: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """RVO2 ``linearProgram1`` on line ``i`` against the masked lines before it: (feasible [B], result [B, 2])."""
    p_i, d_i = point[:, i], direction[:, i]
    dot = _dot(p_i, d_i)
    disc = dot * dot + radius * radius - _dot(p_i, p_i)
    ok = disc >= 0
    sq = torch.sqrt(disc.clamp(min=0.0))
    t_left, t_right = -dot - sq, -dot + sq
    if i > 0:
        pj, dj, mj = point[:, :i], direction[:, :i], mask[:, :i]
        denom = _det(d_i[:, None], dj)
        numer = _det(dj, p_i[:, None] - pj)
        parallel = denom.abs() <= EPSILON
        ok = ok & ~(mj & parallel & (numer < 0)).any(-1)
        t = numer / torch.where(parallel, torch.ones_like(denom), denom)
        inf = torch.full_like(t, math.inf)
        t_right = torch.minimum(t_right, torch.where(mj & ~parallel & (denom >= 0), t, inf).amin(-1))
        t_left = torch.maximum(t_left, torch.where(mj & ~parallel & (denom < 0), t, -inf).amax(-1))
        ok = ok & (t_left <= t_right)
    if direction_opt:
        t = torch.where(_dot(opt, d_i) > 0, t_right, t_left)
    else:
        t = _dot(d_i, opt - p_i)
        t = torch.maximum(torch.minimum(t, t_right), t_left)
    t = torch.nan_to_num(t, nan=0.0, posinf=0.0, neginf=0.0)
    return ok, p_i + t[:, None] * d_i


def linear_program2(
    point: torch.Tensor,
    direction: torch.Tensor,
    mask: torch.Tensor,
    radius: torch.Tensor,
    opt: torch.Tensor,
    direction_opt: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """RVO2 ``linearProgram2``: (index of the first line that failed, L when none [B], result [B, 2])."""
    b, n = mask.shape
    if direction_opt:
        result = opt * radius[:, None]
    else:
        norm = torch.linalg.vector_norm(opt, dim=-1, keepdim=True)
        outside = norm > radius[:, None]
        result = torch.where(outside, opt / norm.clamp(min=1e-12) * radius[:, None], opt)
    fail = torch.full((b,), n, dtype=torch.long)
    running = torch.ones(b, dtype=torch.bool)
    for i in range(n):
        viol = running & mask[:, i] & (_det(direction[:, i], point[:, i] - result) > 0)
        if not bool(viol.any()):
            continue
        ok, res = linear_program1(point, direction, mask, i, radius, opt, direction_opt)
        result = torch.where((viol & ok)[:, None], res, result)
        failed = viol & ~ok
        fail = torch.where(failed, torch.full_like(fail, i), fail)
        running = running & ~failed
    return fail, result


def linear_program3(
    point: torch.Tensor,
    direction: torch.Tensor,
    mask: torch.Tensor,
    begin: torch.Tensor,
    radius: torch.Tensor,
    result: torch.Tensor,
) -> torch.Tensor:
    """RVO2 ``linearProgram3`` (no hard obstacle lines): the velocity minimising the largest violation."""
    b, n = mask.shape
    distance = torch.zeros(b, dtype=point.dtype)
    for i in range(n):
        act = (begin <= i) & mask[:, i] & (_det(direction[:, i], point[:, i] - result) > distance)
        if not bool(act.any()):
            continue
        p_i, d_i = point[:, i], direction[:, i]
        if i == 0:
            proj_p = point[:, :0]
            proj_d = direction[:, :0]
            keep = mask[:, :0]
        else:
            pj, dj = point[:, :i], direction[:, :i]
            det_ij = _det(d_i[:, None], dj)
            parallel = det_ij.abs() <= EPSILON
            same = _dot(d_i[:, None], dj) > 0
            keep = mask[:, :i] & ~(parallel & same)
            s = _det(dj, p_i[:, None] - pj) / torch.where(parallel, torch.ones_like(det_ij), det_ij)
            mid = 0.5 * (p_i[:, None] + pj)
            proj_p = torch.where(parallel[..., None], mid, p_i[:, None] + s[..., None] * d_i[:, None])
            dd = dj - d_i[:, None]
            proj_d = dd / torch.linalg.vector_norm(dd, dim=-1, keepdim=True).clamp(min=1e-12)
        opt = torch.stack([-d_i[:, 1], d_i[:, 0]], dim=-1)
        fail, res = linear_program2(proj_p, proj_d, keep, radius, opt, True)
        result = torch.where((act & (fail >= i))[:, None], res, result)
        distance = torch.where(act, _det(d_i, p_i - result), distance)
    return result


def orca_velocity(
    velocity: torch.Tensor,
    pref_velocity: torch.Tensor,
    max_speed: torch.Tensor | float,
    rel_pos: torch.Tensor,
    other_vel: torch.Tensor,
    combined_radius: torch.Tensor,
    responsibility: torch.Tensor,
    time_horizon: torch.Tensor,
    mask: torch.Tensor,
    time_step: float,
) -> torch.Tensor:
    """New velocity [B, 2] of an ORCA agent (RVO2 ``computeNewVelocity``) given its L neighbours [B, L, ...].

    Lines are processed in the order given (RVO2 sorts agent neighbours by distance); masked-out lines are
    ignored. ``max_speed`` is a float or [B].
    """
    b = velocity.shape[0]
    radius = torch.as_tensor(max_speed, dtype=velocity.dtype).expand(b).clone()
    point, direction = orca_lines(
        rel_pos, velocity[:, None, :] - other_vel, combined_radius, responsibility, time_horizon, velocity, time_step
    )
    fail, result = linear_program2(point, direction, mask, radius, pref_velocity, False)
    need = fail < mask.shape[1]
    if bool(need.any()):
        begin = torch.where(need, fail, torch.full_like(fail, 1 << 30))
        r3 = linear_program3(point, direction, mask, begin, radius, result)
        result = torch.where(need[:, None], r3, result)
    return result


# --- the controller -------------------------------------------------------------------------------------


class ORCAController(Controller):
    """``controller=orca``: ORCA among tracked pedestrians and static scan points (see the module docstring)."""

    config_cls = ORCAConfig
    needs_tracks = True

    def __init__(self, config: ORCAConfig | None = None, robot: RobotConfig | None = None) -> None:
        super().__init__(
            in_keys=[
                "scan",
                "local_goal",
                "final_goal",
                "prev_command",
                ("tracks", "mean"),
                ("tracks", "valid"),
                ("tracks", "confirmed"),
            ],
            robot=robot,
        )
        self.cfg = config or ORCAConfig()

    def neighbours(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        """The ORCA neighbours of every environment, nearest first: rel_pos, vel, radius, resp, tau, mask [B, L]."""
        c, r = self.cfg, self.robot
        scan = td.get("scan")
        b, nb = scan.shape
        mean = td.get(("tracks", "mean")).to(torch.float32)
        tv = td.get(("tracks", "valid")).to(torch.bool) & td.get(("tracks", "confirmed")).to(torch.bool)
        own = c.footprint_radius + c.safety_margin
        # Pedestrians: the max_neighbors nearest valid tracks within neighbor_dist.
        ped_pos, ped_vel = mean[..., :2], mean[..., 2:4]
        pd = torch.linalg.vector_norm(ped_pos, dim=-1)
        pd = torch.where(tv & (pd < c.neighbor_dist), pd, torch.full_like(pd, math.inf))
        k = min(c.max_neighbors, pd.shape[1])
        pd_k, pi = pd.topk(k, dim=-1, largest=False) if k else (pd[:, :0], pd[:, :0].long())
        a_pos = torch.gather(ped_pos, 1, pi[..., None].expand(-1, -1, 2))
        a_vel = torch.gather(ped_vel, 1, pi[..., None].expand(-1, -1, 2))
        a_mask = torch.isfinite(pd_k)
        # Static: scan points not explained by a track, nearest per sector, within RVO2's obstacle range.
        pts, valid = common.scan_points(scan)
        if mean.shape[1]:
            dtrk = torch.cdist(pts, ped_pos)  # [B, R, M]
            near_trk = ((dtrk <= c.pedestrian_radius + c.explain_margin) & tv[:, None, :]).any(-1)
            valid = valid & ~near_trk
        s = c.num_sectors
        if s:
            rng = torch.where(valid, torch.linalg.vector_norm(pts, dim=-1), torch.full((b, nb), math.inf))
            per = math.ceil(nb / s)
            pad = per * s - nb
            rng_p = torch.cat([rng, torch.full((b, pad), math.inf)], dim=1).reshape(b, s, per)
            pts_p = torch.cat([pts, torch.zeros(b, pad, 2)], dim=1).reshape(b, s, per, 2)
            smin, sidx = rng_p.min(dim=-1)
            s_pos = torch.gather(pts_p, 2, sidx[..., None, None].expand(-1, -1, 1, 2))[:, :, 0]
            reach = c.time_horizon_obst * r.v_max + own + c.obstacle_radius
            s_mask = torch.isfinite(smin) & (smin < reach)
        else:
            s_pos, s_mask, smin = torch.zeros(b, 0, 2), torch.zeros(b, 0, dtype=torch.bool), torch.zeros(b, 0)
        rel_pos = torch.cat([a_pos, s_pos], dim=1)
        vel = torch.cat([a_vel, torch.zeros_like(s_pos)], dim=1)
        radius = torch.cat(
            [torch.full_like(pd_k, own + c.pedestrian_radius), torch.full_like(smin, own + c.obstacle_radius)], dim=1
        )
        resp = torch.cat([torch.full_like(pd_k, 0.5), torch.ones_like(smin)], dim=1)
        tau = torch.cat([torch.full_like(pd_k, c.time_horizon), torch.full_like(smin, c.time_horizon_obst)], dim=1)
        mask = torch.cat([a_mask, s_mask], dim=1)
        # Nearest first (RVO2 keeps its neighbour lists sorted by distance); masked lines last.
        key = torch.where(mask, torch.linalg.vector_norm(rel_pos, dim=-1), torch.full_like(radius, math.inf))
        order = key.argsort(dim=-1)
        n_used = int(mask.sum(-1).max()) if mask.numel() else 0
        order = order[:, :n_used]

        def g(t: torch.Tensor) -> torch.Tensor:
            if t.dim() == 3:
                return torch.gather(t, 1, order[..., None].expand(-1, -1, t.shape[-1]))
            return torch.gather(t, 1, order)

        return {
            "rel_pos": g(rel_pos),
            "vel": g(vel),
            "radius": g(radius),
            "resp": g(resp),
            "tau": g(tau),
            "mask": g(mask),
        }

    @torch.no_grad()
    def plan(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        """Holonomic ORCA velocity ``v_h`` [B, 2] and the unicycle ``command`` [B, 2] for every environment."""
        c, r = self.cfg, self.robot
        scan, prev, goal, final = common.inputs(td)
        b = scan.shape[0]
        nb = self.neighbours(td)
        v0 = prev[:, 0].clamp(0.0, r.v_max)
        velocity = torch.stack([v0, torch.zeros_like(v0)], dim=-1)
        gdist = torch.linalg.vector_norm(goal, dim=-1, keepdim=True).clamp(min=1e-9)
        fdist = torch.linalg.vector_norm(final, dim=-1, keepdim=True)
        scale = (fdist / c.slowdown_distance).clamp(max=1.0) if c.slowdown_distance > 0 else torch.ones_like(fdist)
        pref = goal / gdist * r.v_max * scale
        vh = orca_velocity(
            velocity, pref, r.v_max, nb["rel_pos"], nb["vel"], nb["radius"], nb["resp"], nb["tau"], nb["mask"], c.dt
        )
        speed = torch.linalg.vector_norm(vh, dim=-1)
        heading = torch.where(speed > 1e-6, torch.atan2(vh[:, 1], vh[:, 0]), torch.zeros(b))
        v = torch.where(heading.abs() < math.pi / 2, speed * torch.cos(heading), torch.zeros(b))
        w = c.heading_gain * heading
        command = common.clamp_command(torch.stack([v, w], dim=-1), r)
        command = torch.where(common.blind(scan)[:, None], torch.zeros_like(command), command)
        lo, hi = common.accel_window(prev, r, c.dt)
        command = torch.maximum(torch.minimum(command, hi), lo)
        return {"v_h": vh, "command": command, **nb}

    def act(self, td: TensorDictBase) -> torch.Tensor:
        return self.command_action(self.plan(td)["command"])
