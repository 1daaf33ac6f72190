"""Social-force pedestrians, batched over environments (constants in :class:`PedestrianConfig`).

Acceleration of pedestrian i (Helbing and Molnar 1995; exponential form of Helbing, Farkas, Vicsek 2000)::

    a_i = (v0_i e_i - v_i) / tau                                   drive towards the current waypoint
        + sum_j  A   exp((r_i + r_j - d_ij) / B)   w(phi_ij) n_ij   other pedestrians
        +        A_r exp((r_i + r_R - d_iR) / B_r) w(phi_iR) n_iR   the robot
        + sum_k  A_w exp((r_i - d_ik) / B_w) n_ik                  walls, box edges, static circles

with ``n`` the unit vector from the other body to i and ``w(phi) = lambda + (1 - lambda)(1 + cos phi)/2``,
``phi`` the angle between i's heading and the direction to the other body. For agents ``n`` is replaced by
``n + k R90 n`` (``k = evasion``): a sideways component that breaks the head-on deadlocks of the plain model
in narrow corridors (both parties turn the same way relative to each other, so they step apart). Speeds are capped at
``max_speed_factor * v0``; after each step a pedestrian closer than its radius to a wall is pushed back out
(no tunnelling since the cap keeps a step below the radius). Routes are walked forth and back, with a pause of
``ped_wait`` seconds at each end.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from dugmr._numba import pack_params
from dugmr.sim import kernels
from dugmr.sim.config import PEDESTRIAN_MODES, PedestrianConfig
from dugmr.sim.geometry import closest_point_on_segments

REACTIVE, ANIMATED, UNAWARE = (PEDESTRIAN_MODES.index(m) for m in ("reactive", "animated", "unaware"))
VIEW_SPEED = 0.2  # m/s: below it a pedestrian's view faces its next waypoint, not its (noisy) velocity


def _anisotropy(heading: torch.Tensor, towards: torch.Tensor, lam: float) -> torch.Tensor:
    """w(phi) for unit ``heading`` [..., 2] and unit ``towards`` (from i to the other body) [..., 2]."""
    cos_phi = (heading * towards).sum(-1)
    return lam + (1 - lam) * (1 + cos_phi) / 2


def _evade(n: torch.Tensor, k: float) -> torch.Tensor:
    """``n + k R90 n``: repulsion turned sideways so that two bodies meeting head-on step apart laterally."""
    return torch.stack([n[..., 0] - k * n[..., 1], n[..., 1] + k * n[..., 0]], dim=-1)


Param = float | torch.Tensor  # a scalar of the config, or [B, P] per-pedestrian values (state["ped_traits"])


def _notice(
    state: dict[str, torch.Tensor],
    heading: torch.Tensor,  # [B, P, 2] unit
    n_r: torch.Tensor,  # [B, P, 2] unit, from the robot to the pedestrian
    d_r: torch.Tensor,  # [B, P] centre distance
    mask: torch.Tensor,  # [B, P] real pedestrians (padding keeps 0)
    an: dict[str, Param],  # the animated_* entries of kernels.PED_PARAMS / PED_TRAITS
    dt: float,
) -> torch.Tensor:
    """Whether each pedestrian has had the robot in its forward field of view (within ``view_range``), moving
    no faster than ``notice_below_speed``, for at least ``reaction_delay`` s without a break; updates
    ``state["ped_seen"]`` (s of continuous sight). The robot's speed: ``state["command"]``'s executed v."""
    cos_phi = -(heading * n_r).sum(-1)
    in_view = (cos_phi >= an["animated_cos_half_fov"]) & (d_r <= an["animated_view_range"])
    if "command" in state:
        in_view = in_view & (state["command"][:, :1].abs() <= an["animated_notice_speed"])
    seen = state.get("ped_seen")
    seen = torch.zeros_like(d_r) if seen is None else seen
    seen = torch.where(in_view & mask, seen + dt, torch.zeros_like(seen))
    state["ped_seen"] = seen
    return in_view & (seen >= an["animated_delay"] - 1e-6)  # the 1e-6: a delay of n steps is n steps, not n + 1


def _scalar_params(cfg: PedestrianConfig) -> dict[str, float]:
    """The :data:`kernels.PED_TRAITS` entries of ``cfg``'s scalars (the field of view and the stop angle as the
    cosines of their half angles)."""
    an = cfg.animated
    return {
        "animated_strength": an.robot_strength,
        "animated_range": an.robot_range,
        "animated_cos_half_fov": math.cos(math.radians(an.fov) / 2),
        "animated_view_range": an.view_range,
        "animated_delay": an.reaction_delay,
        "animated_stop_distance": an.stop_distance,
        "animated_cos_half_stop": math.cos(math.radians(an.stop_angle) / 2),
        "animated_notice_speed": an.notice_below_speed,
        "robot_strength": cfg.robot_strength,
        "robot_range": cfg.robot_range,
    }


# kernels.PED_TRAITS entry -> (ranges section, field, whether the field is an angle stored as cos(half angle))
_TRAIT_SOURCES: dict[str, tuple[str, str, bool]] = {
    "animated_strength": ("animated_ranges", "robot_strength", False),
    "animated_range": ("animated_ranges", "robot_range", False),
    "animated_cos_half_fov": ("animated_ranges", "fov", True),
    "animated_view_range": ("animated_ranges", "view_range", False),
    "animated_delay": ("animated_ranges", "reaction_delay", False),
    "animated_stop_distance": ("animated_ranges", "stop_distance", False),
    "animated_cos_half_stop": ("animated_ranges", "stop_angle", True),
    "animated_notice_speed": ("animated_ranges", "notice_below_speed", False),
    "robot_strength": ("reactive_ranges", "robot_strength", False),
    "robot_range": ("reactive_ranges", "robot_range", False),
}


def traits_active(cfg: PedestrianConfig) -> bool:
    """Whether ``cfg`` draws per-pedestrian values (a range in ``animated_ranges`` or ``reactive_ranges``)."""
    return cfg.animated_ranges.active() or cfg.reactive_ranges.active()


def draw_traits(cfg: PedestrianConfig, k: int, p: int, gen: torch.Generator) -> torch.Tensor:
    """Per-pedestrian values [k, p, len(kernels.PED_TRAITS)] (float32) of the ranged parameters: each one
    uniform in its ``[low, high]`` (one draw per pedestrian and parameter, all of them from one
    ``torch.rand`` in float64, also for parameters without a range, so the stream does not depend on which
    are ranged), else the scalar. Angles are stored as ``cos(angle / 2)``, as the kernels read them; a
    zero-width range ``[x, x]`` gives exactly the scalar ``x``."""
    scalars = _scalar_params(cfg)
    u = torch.rand(k, p, len(kernels.PED_TRAITS), generator=gen, dtype=torch.float64)
    cols = []
    for j, name in enumerate(kernels.PED_TRAITS):
        section, fld, angle = _TRAIT_SOURCES[name]
        pair = getattr(getattr(cfg, section), fld)
        if pair is None:
            cols.append(torch.full((k, p), scalars[name], dtype=torch.float64))
            continue
        lo, hi = float(pair[0]), float(pair[1])
        v = lo + (hi - lo) * u[..., j]
        cols.append(torch.cos(torch.deg2rad(v) / 2) if angle else v)
    return torch.stack(cols, dim=-1).to(torch.float32)


def ped_params(cfg: PedestrianConfig) -> np.ndarray:
    """The social-force constants for :func:`dugmr.sim.kernels.ped_step`: slot ``kernels.PED_PARAMS.index(n)``
    holds the field ``n`` of ``cfg`` (a new constant: see the comment at ``PED_PARAMS``)."""
    derived = _scalar_params(cfg)
    values = {n: derived[n] if n in derived else getattr(cfg, n) for n in kernels.PED_PARAMS}
    return pack_params(kernels.PED_PARAMS, values, "ped_params")


def step_pedestrians(
    state: dict[str, torch.Tensor],
    robot_xy: torch.Tensor,  # [B, 2]
    robot_radius: float,
    cfg: PedestrianConfig,
    dt: float,
    backend: str = "auto",
) -> None:
    """Advance pedestrians one step in place. ``state`` holds (shapes [B, P, ...]):

    ``ped_pos``, ``ped_vel``, ``ped_wp`` (int, waypoint index), ``ped_dir`` (+1 / -1), ``ped_timer`` (s of
    pause left), and the world's ``ped_route``, ``ped_route_len``, ``ped_speed``, ``ped_radius``,
    ``ped_wait``, ``ped_mask``, ``segments``, ``seg_mask``, ``circles``, ``circ_mask``; optionally
    ``ped_traits`` [B, P, len(kernels.PED_TRAITS)] (:func:`draw_traits`), per-pedestrian values that replace
    the config's scalars of those parameters.
    """
    pos, vel = state["ped_pos"], state["ped_vel"]
    b, p = pos.shape[:2]
    if p == 0:
        return
    mask = state["ped_mask"]
    geo = (state["segments"], state["seg_mask"], state["circles"], state["circ_mask"])
    if kernels.selected(backend, pos.device):  # the fused kernel computes exactly the torch code below
        state.update(kernels.ped_step(state, robot_xy, robot_radius, ped_params(cfg), dt))
        return
    radius = state["ped_radius"]
    route = state["ped_route"]  # [B, P, W, 2]
    wp = state["ped_wp"]
    target = route.gather(2, wp[..., None, None].expand(b, p, 1, 2))[:, :, 0]  # [B, P, 2]

    # Waypoint reached: advance along the route, reverse at the ends and pause there.
    to_t = target - pos
    dist_t = torch.linalg.vector_norm(to_t, dim=-1)
    reached = dist_t < cfg.waypoint_tolerance
    last = state["ped_route_len"] - 1
    nxt = wp + state["ped_dir"]
    at_end = reached & ((nxt > last) | (nxt < 0))
    new_dir = torch.where(at_end, -state["ped_dir"], state["ped_dir"])
    new_wp = torch.where(reached, (wp + new_dir).clamp(min=0).minimum(last), wp)
    state["ped_dir"] = new_dir
    state["ped_wp"] = new_wp
    # Pauses: ped_wait at the route ends, ped_pause at an intermediate waypoint that has one (else the timer
    # runs on, so that a world without pauses steps exactly as before they existed).
    pause_here = state["ped_pause"].gather(2, wp[..., None])[..., 0] if "ped_pause" in state else None
    timer = (state["ped_timer"] - dt).clamp(min=0.0)
    if pause_here is not None:
        timer = torch.where(reached & (pause_here > 0), pause_here, timer)
    state["ped_timer"] = torch.where(at_end, state["ped_wait"], timer)
    target = route.gather(2, new_wp[..., None, None].expand(b, p, 1, 2))[:, :, 0]
    to_t = target - pos
    e = to_t / torch.linalg.vector_norm(to_t, dim=-1, keepdim=True).clamp_min(1e-6)
    speed = torch.linalg.vector_norm(vel, dim=-1, keepdim=True)
    heading = torch.where(speed > 1e-3, vel / speed.clamp_min(1e-6), e)

    # The robot, as each pedestrian's behaviour mode perceives it (PEDESTRIAN_MODES: reactive, animated, unaware):
    # its geometry and whether an animated pedestrian has noticed it, before the preferred velocity, which an
    # animated pedestrian that has the robot on its way ahead sets to 0 (AnimatedConfig.stop_distance).
    mode = state.get("ped_mode")
    # the perception constants: the config's scalars, or per pedestrian where the world drew them
    prm: dict[str, Param] = dict(_scalar_params(cfg))
    traits = state.get("ped_traits")
    if traits is not None:
        prm.update({name: traits[..., j] for j, name in enumerate(kernels.PED_TRAITS)})
    robot_terms = cfg.robot_strength > 0 or mode is not None or traits is not None
    stop = torch.zeros_like(mask)
    if robot_terms:
        diff_r = pos - robot_xy[:, None, :]
        d_r = torch.linalg.vector_norm(diff_r, dim=-1).clamp_min(1e-6)
        n_r = diff_r / d_r[..., None]
        if mode is not None:
            # a pedestrian looks where it walks, or, slower than VIEW_SPEED (stopping, standing), towards its
            # next waypoint: the direction of a near-zero velocity is noise
            look = torch.where(speed > VIEW_SPEED, heading, e)
            noticed = (mode == ANIMATED) & _notice(state, look, n_r, d_r, mask, prm, dt)
            ahead = -(e * n_r).sum(-1) >= prm["animated_cos_half_stop"]
            stop = noticed & (d_r <= prm["animated_stop_distance"]) & ahead
    v0 = torch.where((state["ped_timer"] > 0) | stop, torch.zeros_like(state["ped_speed"]), state["ped_speed"])
    acc = (v0[..., None] * e - vel) / cfg.tau

    # Other pedestrians.
    diff = pos[:, :, None, :] - pos[:, None, :, :]  # [B, P, P, 2] from j to i
    d = torch.linalg.vector_norm(diff, dim=-1).clamp_min(1e-6)
    n = diff / d[..., None]
    pair = mask[:, :, None] & mask[:, None, :] & ~torch.eye(p, dtype=torch.bool)[None]
    if "ped_party" in state:  # members of a walking group keep formation on their offset routes: no repulsion
        party = state["ped_party"]
        pair = pair & ~((party[:, :, None] == party[:, None, :]) & (party[:, :, None] >= 0))
    mag = cfg.agent_strength * torch.exp((radius[:, :, None] + radius[:, None, :] - d) / cfg.agent_range)
    mag = mag * _anisotropy(heading[:, :, None, :], -n, cfg.anisotropy) * pair
    acc = acc + (mag[..., None] * _evade(n, cfg.evasion)).sum(dim=2)

    # The robot's social force, by mode.
    if robot_terms:
        if mode is None:  # a state without modes: every pedestrian reactive
            mag_r = prm["robot_strength"] * torch.exp((radius + robot_radius - d_r) / prm["robot_range"])
        else:
            strength = torch.where(mode == REACTIVE, prm["robot_strength"], 0.0)
            strength = torch.where(noticed, prm["animated_strength"], strength)
            rng = torch.where(mode == ANIMATED, prm["animated_range"], prm["robot_range"])
            mag_r = strength * torch.exp((radius + robot_radius - d_r) / rng)
        acc = acc + (mag_r * _anisotropy(heading, -n_r, cfg.anisotropy))[..., None] * _evade(n_r, cfg.evasion)

    # Walls and static circles.
    acc = acc + static_force_torch(pos, radius, mask, e, *geo, cfg.wall_strength, cfg.wall_range, cfg.slide)

    vel = vel + dt * acc
    cap = (cfg.max_speed_factor * state["ped_speed"])[..., None]
    sp = torch.linalg.vector_norm(vel, dim=-1, keepdim=True)
    vel = vel * torch.where(sp > cap, cap / sp.clamp_min(1e-6), torch.ones_like(sp))
    new_pos = pos + dt * vel

    # Hard constraint: never closer than the radius to a wall or a static circle.
    new_pos = push_out_torch(new_pos, radius, *geo)
    vel = (new_pos - pos) / dt
    state["ped_pos"] = torch.where(mask[..., None], new_pos, pos)
    state["ped_vel"] = torch.where(mask[..., None], vel, torch.zeros_like(vel))


def static_force_torch(
    pos: torch.Tensor,  # [B, P, 2]
    radius: torch.Tensor,  # [B, P]
    mask: torch.Tensor,  # [B, P]
    desired: torch.Tensor,  # [B, P, 2] unit desired direction
    segments: torch.Tensor,
    seg_mask: torch.Tensor,
    circles: torch.Tensor,
    circ_mask: torch.Tensor,
    strength: float,
    rng: float,
    slide: float,
) -> torch.Tensor:
    """Repulsion [B, P, 2] from walls and static circles, ``A_w exp((r_i - d_ik) / B_w)`` times
    ``n_ik + slide * max(0, -e.n_ik) * s t_ik``: ``t`` the tangent, ``s`` the side of it that the desired
    direction ``e`` points to (+1 when e is exactly head-on). The tangential part lets a pedestrian walking
    into an obstacle slide round it instead of stopping dead; walking along a wall (e.n = 0) it vanishes.
    """

    def push(n: torch.Tensor, mag: torch.Tensor) -> torch.Tensor:  # n [B, P, K, 2] unit, mag [B, P, K]
        t = torch.stack([-n[..., 1], n[..., 0]], dim=-1)
        e = desired[:, :, None, :]
        side = torch.where((e * t).sum(-1) < 0, -1.0, 1.0)
        into = (-(e * n).sum(-1)).clamp(min=0.0)
        return (mag[..., None] * (n + (slide * into * side)[..., None] * t)).sum(dim=2)

    q = closest_point_on_segments(pos, segments)  # [B, P, S, 2]
    diff = pos[:, :, None, :] - q
    d = torch.linalg.vector_norm(diff, dim=-1).clamp_min(1e-6)
    mag = strength * torch.exp((radius[..., None] - d) / rng) * seg_mask[:, None]
    force = push(diff / d[..., None], mag)
    if circles.shape[1] > 0:
        diff_c = pos[:, :, None, :] - circles[:, None, :, :2]
        d_c = torch.linalg.vector_norm(diff_c, dim=-1).clamp_min(1e-6)
        gap = d_c - circles[:, None, :, 2]
        mag_c = strength * torch.exp((radius[..., None] - gap) / rng) * circ_mask[:, None]
        force = force + push(diff_c / d_c[..., None], mag_c)
    return force * mask[..., None]


def push_out_torch(
    pos: torch.Tensor,
    radius: torch.Tensor,
    segments: torch.Tensor,
    seg_mask: torch.Tensor,
    circles: torch.Tensor,
    circ_mask: torch.Tensor,
    passes: int = 2,
) -> torch.Tensor:
    """Project positions out of walls, then static circles, ``passes`` times (two resolve corners)."""
    for _ in range(passes):
        q = closest_point_on_segments(pos, segments)  # [B, P, S, 2]
        diff = pos[:, :, None, :] - q
        d = torch.linalg.vector_norm(diff, dim=-1)
        pen = (radius[..., None] - d).clamp(min=0.0) * seg_mask[:, None]
        pos = pos + (pen[..., None] * diff / d.clamp_min(1e-6)[..., None]).sum(dim=2)
        if circles.shape[1] > 0:
            diff_c = pos[:, :, None, :] - circles[:, None, :, :2]
            d_c = torch.linalg.vector_norm(diff_c, dim=-1)
            pen_c = (radius[..., None] + circles[:, None, :, 2] - d_c).clamp(min=0.0) * circ_mask[:, None]
            pos = pos + (pen_c[..., None] * diff_c / d_c.clamp_min(1e-6)[..., None]).sum(dim=2)
    return pos
