"""Compiled CPU kernels (numba, ``parallel=True`` over environments).

The simulator's hot spots run here when numba is installed and tensors live on the CPU:

* :func:`raycast`: the LiDAR. Instead of testing every beam against every primitive (``B*R*(S+C)``), each
  segment or circle is tested only against the beams inside the angular interval it subtends from the
  sensor, widened by one beam on each side; primitives beyond the maximum range are skipped. The result
  equals :func:`dugmr.sim.geometry.raycast_torch` (tested on random scenes).
* :func:`plan`: the planner's cost-to-go field by Dijkstra (binary heap) and the look-ahead table; equal
  to the Jacobi relaxation in :mod:`dugmr.sim.planner` (same 8-connected graph, same fixed point).
* :func:`cell_costs`, :func:`ped_step` (with the wall projection :func:`_push_out_near`),
  :func:`robot_step`, :func:`scan_noise`: planner costs, the fused social-force and robot steps and the scan
  noise, equal to their torch references (docs/architecture.md, section 5, lists each pair and its test).

Tensors are shared with numpy without copies.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import numpy as np
import torch

from dugmr._numba import pack_params, parallel_chunks, run_chunked
from dugmr.rewards import NOMINAL_TERMS

try:  # numba is a declared dependency, but the torch path must keep working without it.
    import numba
    from numba import njit, prange

    from dugmr._atomics import atomic_store

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    AVAILABLE = False

_FORCE_CUTOFF = 20.0  # obstacle forces below exp(-20) of A_w are not evaluated (see _ped_step_kernel)

# --- Named parameter slots --------------------------------------------------------------------------------
# Each fused step reads its constants from one float64 vector; its packer builds the vector from the names
# below (dugmr._numba.pack_params: every slot written once) and the kernel reads slot i through the constant
# bound to names[i] (module ints: numba folds them in). Names and constants live in this file because numba's
# cache watches only the source file of a kernel: constants imported from elsewhere could stay frozen stale.
# tests/test_kernel_params.py checks that every constant equals the index of its name.

# robot_step_params: robot, terminations, nominal reward (rewards.RewardConfig fields), planner grid.
ROBOT_PARAMS = (
    "v_max",
    "w_max",
    "acc_v",
    "acc_w",
    "dt",
    "radius",
    "collision_distance",
    "goal_tolerance",
    "max_steps",
    "progress",
    "goal",
    "collision",
    "timeout",
    "near",
    "near_range",
    "near_anchor",
    "close",
    "close_speed",
    "reg_const",
    "reg_turn",
    "reg_turn_free",
    "reg_slow",
    "reg_slow_speed",
    "reg_dv",
    "reg_dv_scale",
    "reg_dw",
    "reg_dw_scale",
    "plan_resolution",
    "plan_rows",
    "plan_cols",
)
(
    _R_V_MAX,
    _R_W_MAX,
    _R_ACC_V,
    _R_ACC_W,
    _R_DT,
    _R_RADIUS,
    _R_COLLISION_DISTANCE,
    _R_GOAL_TOLERANCE,
    _R_MAX_STEPS,
    _R_PROGRESS,
    _R_GOAL,
    _R_COLLISION,
    _R_TIMEOUT,
    _R_NEAR,
    _R_NEAR_RANGE,
    _R_NEAR_ANCHOR,
    _R_CLOSE,
    _R_CLOSE_SPEED,
    _R_REG_CONST,
    _R_REG_TURN,
    _R_REG_TURN_FREE,
    _R_REG_SLOW,
    _R_REG_SLOW_SPEED,
    _R_REG_DV,
    _R_REG_DV_SCALE,
    _R_REG_DW,
    _R_REG_DW_SCALE,
    _R_PLAN_RESOLUTION,
    _R_PLAN_ROWS,
    _R_PLAN_COLS,
) = range(len(ROBOT_PARAMS))

# pedestrians.ped_params: the social-force constants, each the PedestrianConfig field of the same name (the
# animated_* ones: PedestrianConfig.animated's fields, the field of view as the cosine of its half angle). A new
# constant: its name here (anywhere in the tuple), its _P_ constant in the same place below, the field in
# PedestrianConfig, and prm[_P_<NAME>] in _ped_step_kernel.
PED_PARAMS = (
    "tau",
    "agent_strength",
    "agent_range",
    "anisotropy",
    "robot_strength",
    "wall_strength",
    "wall_range",
    "max_speed_factor",
    "waypoint_tolerance",
    "evasion",
    "slide",
    "robot_range",
    "animated_strength",
    "animated_range",
    "animated_cos_half_fov",
    "animated_view_range",
    "animated_delay",
    "animated_stop_distance",
    "animated_cos_half_stop",
    "animated_notice_speed",
)
(
    _P_TAU,
    _P_AGENT_STRENGTH,
    _P_AGENT_RANGE,
    _P_ANISOTROPY,
    _P_ROBOT_STRENGTH,
    _P_WALL_STRENGTH,
    _P_WALL_RANGE,
    _P_MAX_SPEED_FACTOR,
    _P_WAYPOINT_TOLERANCE,
    _P_EVASION,
    _P_SLIDE,
    _P_ROBOT_RANGE,
    _P_ANIMATED_STRENGTH,
    _P_ANIMATED_RANGE,
    _P_ANIMATED_COS_HALF_FOV,
    _P_ANIMATED_VIEW_RANGE,
    _P_ANIMATED_DELAY,
    _P_ANIMATED_STOP_DISTANCE,
    _P_ANIMATED_COS_HALF_STOP,
    _P_ANIMATED_NOTICE_SPEED,
) = range(len(PED_PARAMS))
# The world state's optional ``ped_traits`` [B, P, len(PED_TRAITS)] (dugmr.sim.pedestrians.draw_traits): per
# pedestrian values of these PED_PARAMS entries (PedestrianConfig.animated_ranges / reactive_ranges), which
# then replace the scalars of prm pedestrian by pedestrian. A state without it uses the scalars.
PED_TRAITS = (
    "animated_strength",
    "animated_range",
    "animated_cos_half_fov",
    "animated_view_range",
    "animated_delay",
    "animated_stop_distance",
    "animated_cos_half_stop",
    "animated_notice_speed",
    "robot_strength",
    "robot_range",
)
(
    _PT_ANIMATED_STRENGTH,
    _PT_ANIMATED_RANGE,
    _PT_ANIMATED_COS_HALF_FOV,
    _PT_ANIMATED_VIEW_RANGE,
    _PT_ANIMATED_DELAY,
    _PT_ANIMATED_STOP_DISTANCE,
    _PT_ANIMATED_COS_HALF_STOP,
    _PT_ANIMATED_NOTICE_SPEED,
    _PT_ROBOT_STRENGTH,
    _PT_ROBOT_RANGE,
) = range(len(PED_TRAITS))
if not set(PED_TRAITS) <= set(PED_PARAMS):  # pragma: no cover - a guard for edits of the tuples above
    raise RuntimeError(f"sim/kernels.py: PED_TRAITS {PED_TRAITS} must name PED_PARAMS entries")
_VIEW_SPEED = 0.2  # m/s, dugmr.sim.pedestrians.VIEW_SPEED (spelled here for numba's cache, checked in the tests)
# ped_mode codes (dugmr.sim.config.PEDESTRIAN_MODES; spelled here for numba's cache, checked in the tests)
_MODE_REACTIVE, _MODE_ANIMATED, _MODE_UNAWARE = 0, 1, 2

# Rows of robot_step's reward-term output: rewards.NOMINAL_TERMS. The row constants are spelled here (the cache
# reason above) and the names checked against the term list at import, so a term added, renamed or moved there
# fails here instead of landing in a stale row; the output's height is len(NOMINAL_TERMS).
ROBOT_TERMS = ("progress", "goal", "collision", "timeout", "near", "close", "reg")
if ROBOT_TERMS != NOMINAL_TERMS:  # pragma: no cover - a guard for edits of rewards.py
    raise RuntimeError(
        f"sim/kernels.py:ROBOT_TERMS {ROBOT_TERMS} must equal rewards.NOMINAL_TERMS {NOMINAL_TERMS}: "
        "update _robot_step_kernel's reward terms and their _T_ rows"
    )
_T_PROGRESS, _T_GOAL, _T_COLLISION, _T_TIMEOUT, _T_NEAR, _T_CLOSE, _T_REG = range(len(NOMINAL_TERMS))

if AVAILABLE:

    @njit(cache=True, inline="always")
    def _seg_offset(px, py, seg, b, s):  # pragma: no cover
        """p minus its closest point on segment ``seg[b, s]`` (x1, y1, x2, y2)."""
        ax = seg[b, s, 0]
        ay = seg[b, s, 1]
        ex = seg[b, s, 2] - ax
        ey = seg[b, s, 3] - ay
        u = min(1.0, max(0.0, ((px - ax) * ex + (py - ay) * ey) / max(ex * ex + ey * ey, 1e-9)))
        return px - ax - u * ex, py - ay - u * ey

    @njit(cache=True)
    def _raycast_env(
        b, ox, oy, heading, cos_rel, sin_rel, seg, seg_mask, circ, circ_mask, max_range, out
    ):  # pragma: no cover
        # cos_rel / sin_rel: the beams' angles relative to the heading (a table: the trigonometry of 360
        # beams per environment was half of this kernel's time).
        num_beams = cos_rel.shape[0]
        dth = 2.0 * math.pi / num_beams
        ch = math.cos(heading[b])
        sh = math.sin(heading[b])
        dxs = np.empty(num_beams)
        dys = np.empty(num_beams)
        best = np.empty(num_beams)
        for i in range(num_beams):
            dxs[i] = cos_rel[i] * ch - sin_rel[i] * sh
            dys[i] = sin_rel[i] * ch + cos_rel[i] * sh
            best[i] = math.inf
        for s in range(seg.shape[1]):
            if not seg_mask[b, s]:
                continue
            x1 = seg[b, s, 0] - ox[b]
            y1 = seg[b, s, 1] - oy[b]
            x2 = seg[b, s, 2] - ox[b]
            y2 = seg[b, s, 3] - oy[b]
            ex = x2 - x1
            ey = y2 - y1
            len2 = ex * ex + ey * ey
            u0 = 0.0
            if len2 > 0:
                u0 = min(1.0, max(0.0, -(x1 * ex + y1 * ey) / len2))
            px = x1 + u0 * ex
            py = y1 + u0 * ey
            if px * px + py * py > max_range * max_range:
                continue
            a1 = math.atan2(y1, x1) - heading[b]
            a2 = math.atan2(y2, x2) - heading[b]
            span = (a2 - a1 + math.pi) % (2.0 * math.pi) - math.pi
            lo = a1
            if span < 0:
                lo = a2
                span = -span
            i0 = int(math.floor(lo / dth)) - 1
            n = int(math.ceil(span / dth)) + 3
            if n > num_beams:
                n = num_beams
            i0 = i0 % num_beams
            tn = x1 * ey - y1 * ex  # t * denom, the same for every beam
            for k in range(n):
                i = i0 + k
                if i >= num_beams:
                    i -= num_beams
                dx = dxs[i]
                dy = dys[i]
                denom = dx * ey - dy * ex
                if abs(denom) <= 1e-9:
                    continue
                t = tn / denom
                if t < 0.0 or t >= best[i]:
                    continue
                u = (x1 * dy - y1 * dx) / denom
                if u >= 0.0 and u <= 1.0:
                    best[i] = t
        for c in range(circ.shape[1]):
            if not circ_mask[b, c]:
                continue
            cx = circ[b, c, 0] - ox[b]
            cy = circ[b, c, 1] - oy[b]
            r = circ[b, c, 2]
            d2 = cx * cx + cy * cy
            d = math.sqrt(d2)
            if d - r > max_range:
                continue
            cc = d2 - r * r
            if cc <= 0.0:
                for i in range(num_beams):
                    best[i] = 0.0
                continue
            half = math.asin(min(1.0, r / d))
            lo = math.atan2(cy, cx) - heading[b] - half
            i0 = (int(math.floor(lo / dth)) - 1) % num_beams
            n = int(math.ceil(2.0 * half / dth)) + 3
            if n > num_beams:
                n = num_beams
            for k in range(n):
                i = i0 + k
                if i >= num_beams:
                    i -= num_beams
                bb = -(dxs[i] * cx + dys[i] * cy)
                disc = bb * bb - cc
                if disc < 0.0:
                    continue
                sq = math.sqrt(disc)
                t = -bb - sq
                if -bb + sq >= 0.0 and t < best[i]:
                    best[i] = max(t, 0.0)
        for i in range(num_beams):
            out[b, i] = best[i] if best[i] <= max_range else math.inf

    @njit(parallel=True, cache=True)
    def _raycast_kernel(
        ox, oy, heading, cos_rel, sin_rel, seg, seg_mask, circ, circ_mask, max_range, out
    ):  # pragma: no cover
        for b in prange(ox.shape[0]):
            _raycast_env(b, ox, oy, heading, cos_rel, sin_rel, seg, seg_mask, circ, circ_mask, max_range, out)

    # With one numba thread the parallel build is slower than a plain loop (its launch cost): keep both.
    @njit(cache=True)
    def _raycast_serial(
        ox, oy, heading, cos_rel, sin_rel, seg, seg_mask, circ, circ_mask, max_range, out
    ):  # pragma: no cover
        for b in range(ox.shape[0]):
            _raycast_env(b, ox, oy, heading, cos_rel, sin_rel, seg, seg_mask, circ, circ_mask, max_range, out)

    @njit(cache=True, inline="always")
    def _noise_row(b, ranges, noise, uniform, noise_std, dropout, range_min, range_max):  # pragma: no cover
        """Row ``b`` in place: r + std * noise, inf where dropped (uniform < dropout), no return, or out of
        range."""
        sd = noise_std[b]
        p = dropout[b]
        for i in range(ranges.shape[1]):
            r = ranges[b, i]
            v = r + noise[b, i] * sd
            if uniform[b, i] < p or not math.isfinite(r) or v < range_min or v > range_max:
                ranges[b, i] = math.inf
            else:
                ranges[b, i] = v

    @njit(cache=True)  # serial: a parallel launch costs more than this whole pass
    def _scan_noise_kernel(ranges, noise, uniform, noise_std, dropout, range_min, range_max):  # pragma: no cover
        """The scan noise of every environment, in place (see ``_noise_row``)."""
        for b in range(ranges.shape[0]):
            _noise_row(b, ranges, noise, uniform, noise_std, dropout, range_min, range_max)

    @njit(cache=True, nogil=True)
    def _scan_publish_kernel(  # pragma: no cover
        ox,
        oy,
        heading,
        cos_rel,
        sin_rel,
        seg,
        seg_mask,
        circ,
        circ_mask,
        max_range,
        noise,
        uniform,
        noise_std,
        dropout,
        range_min,
        range_max,
        out,
        progress,
        slot,
    ):
        """Ray cast and noise environment by environment, storing ``b + 1`` into ``progress[slot]`` (an
        atomic store) once row ``b`` of ``out`` is final: a consumer on another thread can start on it.
        The same arithmetic as ``_raycast_serial`` followed by ``_scan_noise_kernel``."""
        for b in range(ox.shape[0]):
            _raycast_env(b, ox, oy, heading, cos_rel, sin_rel, seg, seg_mask, circ, circ_mask, max_range, out)
            _noise_row(b, out, noise, uniform, noise_std, dropout, range_min, range_max)
            atomic_store(progress, slot, b + 1)

    @njit(parallel=True, cache=True)
    def _cell_cost_kernel(
        origin, rows, cols, res, seg, seg_mask, circ, circ_mask, blocked, extra, scale, blocked_cost, out
    ):  # pragma: no cover
        # Tiles of 8 x 8 cells: a primitive whose distance from the tile centre, less the tile's half
        # diagonal, exceeds the smallest (distance + half diagonal) cannot be the nearest to any cell of the
        # tile (distances to a segment or circle are 1-Lipschitz), so each cell tests only the few left.
        # The minimum is taken over the same values as a full scan: the result is unchanged.
        tile = 8
        n_env = origin.shape[0]
        n_seg, n_circ = seg.shape[1], circ.shape[1]
        for b in prange(n_env):
            cand_s = np.empty(n_seg, dtype=np.int64)
            cand_c = np.empty(n_circ, dtype=np.int64)
            d_s = np.empty(n_seg)
            d_c = np.empty(n_circ)
            for r0 in range(0, rows, tile):
                r1 = min(r0 + tile, rows)
                for c0 in range(0, cols, tile):
                    c1 = min(c0 + tile, cols)
                    mx = origin[b, 0] + 0.5 * (c0 + c1) * res
                    my = origin[b, 1] + 0.5 * (r0 + r1) * res
                    h = 0.5 * res * math.sqrt((c1 - c0 - 1) ** 2 + (r1 - r0 - 1) ** 2) + 1e-6
                    ub = math.inf
                    for s in range(n_seg):
                        if not seg_mask[b, s]:
                            d_s[s] = math.inf
                            continue
                        dx, dy = _seg_offset(mx, my, seg, b, s)
                        d_s[s] = math.sqrt(dx * dx + dy * dy)
                        ub = min(ub, d_s[s] + h)
                    for k in range(n_circ):
                        if not circ_mask[b, k]:
                            d_c[k] = math.inf
                            continue
                        dx = mx - circ[b, k, 0]
                        dy = my - circ[b, k, 1]
                        d_c[k] = math.sqrt(dx * dx + dy * dy) - circ[b, k, 2]
                        ub = min(ub, d_c[k] + h)
                    ns = 0
                    for s in range(n_seg):
                        if d_s[s] - h <= ub:
                            cand_s[ns] = s
                            ns += 1
                    nc = 0
                    for k in range(n_circ):
                        if d_c[k] - h <= ub:
                            cand_c[nc] = k
                            nc += 1
                    for r in range(r0, r1):
                        py = origin[b, 1] + (r + 0.5) * res
                        for c in range(c0, c1):
                            px = origin[b, 0] + (c + 0.5) * res
                            best = math.inf
                            for j in range(ns):
                                dx, dy = _seg_offset(px, py, seg, b, cand_s[j])
                                d = math.sqrt(dx * dx + dy * dy)
                                if d < best:
                                    best = d
                            for j in range(nc):
                                k = cand_c[j]
                                dx = px - circ[b, k, 0]
                                dy = py - circ[b, k, 1]
                                d = math.sqrt(dx * dx + dy * dy) - circ[b, k, 2]
                                if d < best:
                                    best = d
                            if best < blocked:
                                out[b, r, c] = blocked_cost
                            else:
                                out[b, r, c] = 1.0 + extra * math.exp(-(best - blocked) / scale)

    @njit(cache=True, inline="always")
    def _push_out_near(ox, oy, px, py, r, b, s_ax, s_ay, s_ex, s_ey, s_inv, seg_d2, circ, circ_d):  # pragma: no cover
        """Two passes of :func:`dugmr.sim.pedestrians.push_out_torch` (walls, then static circles) for one body
        of environment ``b`` that moved from (ox, oy) to (px, py); returns the projected (px, py).

        ``s_ax, s_ay, s_ex, s_ey, s_inv``: the environment's segments as origin, edge and 1 / |edge|^2.
        ``seg_d2`` / ``circ_d`` are squared segment distances / circle-centre distances at (ox, oy) (``inf``
        for padding). Distance to a segment or point is 1-Lipschitz, so a primitive farther than
        ``r + |p - o|`` from the old position cannot touch the body: it is skipped without changing the result.
        """
        for _ in range(2):
            mx = px - ox
            my = py - oy
            lim = r + math.sqrt(mx * mx + my * my)
            lim2 = lim * lim
            sx = 0.0
            sy = 0.0
            for s in range(seg_d2.shape[0]):
                if seg_d2[s] > lim2:
                    continue
                u = min(1.0, max(0.0, ((px - s_ax[s]) * s_ex[s] + (py - s_ay[s]) * s_ey[s]) * s_inv[s]))
                dx = px - s_ax[s] - u * s_ex[s]
                dy = py - s_ay[s] - u * s_ey[s]
                d2 = dx * dx + dy * dy
                if d2 < r * r:
                    d = math.sqrt(d2)
                    f = (r - d) / max(d, 1e-6)
                    sx += f * dx
                    sy += f * dy
            px += sx
            py += sy
            mx = px - ox
            my = py - oy
            moved = math.sqrt(mx * mx + my * my)
            sx = 0.0
            sy = 0.0
            for k in range(circ_d.shape[0]):
                if circ_d[k] - moved > r + circ[b, k, 2]:  # inf for padding circles
                    continue
                dx = px - circ[b, k, 0]
                dy = py - circ[b, k, 1]
                d = math.sqrt(dx * dx + dy * dy)
                if d < r + circ[b, k, 2]:
                    f = (r + circ[b, k, 2] - d) / max(d, 1e-6)
                    sx += f * dx
                    sy += f * dy
            px += sx
            py += sy
        return px, py

    @njit(cache=True)
    def _dijkstra_one(cost, gr, gc, out):  # pragma: no cover
        """Exact 8-connected Dijkstra on one grid with a binary heap (lazy deletion)."""
        rows, cols = cost.shape
        n = rows * cols
        for i in range(n):
            out.flat[i] = math.inf
        cap = 8 * n + 1
        heap_d = np.empty(cap)
        heap_i = np.empty(cap, dtype=np.int64)
        size = 0
        out[gr, gc] = 0.0
        heap_d[0] = 0.0
        heap_i[0] = gr * cols + gc
        size = 1
        done = np.zeros(n, dtype=np.bool_)
        sq2 = math.sqrt(2.0)
        while size > 0:
            d = heap_d[0]
            cell = heap_i[0]
            size -= 1
            if size > 0:  # move last to root and sift down
                ld = heap_d[size]
                li = heap_i[size]
                j = 0
                while True:
                    c1 = 2 * j + 1
                    if c1 >= size:
                        break
                    c2 = c1 + 1
                    m = c1
                    if c2 < size and heap_d[c2] < heap_d[c1]:
                        m = c2
                    if heap_d[m] < ld:
                        heap_d[j] = heap_d[m]
                        heap_i[j] = heap_i[m]
                        j = m
                    else:
                        break
                heap_d[j] = ld
                heap_i[j] = li
            if done[cell]:
                continue
            done[cell] = True
            r = cell // cols
            c = cell % cols
            for dr in range(-1, 2):
                for dc in range(-1, 2):
                    if dr == 0 and dc == 0:
                        continue
                    nr = r + dr
                    nc = c + dc
                    if nr < 0 or nr >= rows or nc < 0 or nc >= cols:
                        continue
                    ncell = nr * cols + nc
                    if done[ncell]:
                        continue
                    step = sq2 if (dr != 0 and dc != 0) else 1.0
                    cand = d + step * 0.5 * (cost[r, c] + cost[nr, nc])
                    if cand < out[nr, nc]:
                        out[nr, nc] = cand
                        j = size  # push and sift up
                        size += 1
                        while j > 0:
                            par = (j - 1) // 2
                            if heap_d[par] > cand:
                                heap_d[j] = heap_d[par]
                                heap_i[j] = heap_i[par]
                                j = par
                            else:
                                break
                        heap_d[j] = cand
                        heap_i[j] = ncell

    @njit(parallel=True, cache=True)
    def _plan_kernel(cost, goal_rc, hops, dist, lookahead, next_cell):  # pragma: no cover
        n_env, rows, cols = cost.shape
        n = rows * cols
        sq2 = math.sqrt(2.0)
        for b in prange(n_env):
            _dijkstra_one(cost[b], goal_rc[b, 0], goal_rc[b, 1], dist[b])
            nxt = next_cell[b]
            for r in range(rows):
                for c in range(cols):
                    # Best neighbour strictly downhill (the goal, with none, points to itself).
                    here = dist[b, r, c]
                    best = math.inf
                    bi = r * cols + c
                    for dr in range(-1, 2):
                        for dc in range(-1, 2):
                            if dr == 0 and dc == 0:
                                continue
                            nr = r + dr
                            nc = c + dc
                            if nr < 0 or nr >= rows or nc < 0 or nc >= cols:
                                continue
                            step = sq2 if (dr != 0 and dc != 0) else 1.0
                            if not dist[b, nr, nc] < here:
                                continue
                            cand = dist[b, nr, nc] + step * 0.5 * (cost[b, r, c] + cost[b, nr, nc])
                            if cand < best:
                                best = cand
                                bi = nr * cols + nc
                    nxt[r * cols + c] = bi
            for i in range(n):
                j = i
                for _ in range(hops):
                    j = nxt[j]
                lookahead[b, i] = j

    @njit(cache=True)  # serial: a walk of a few cells per robot
    def _local_path_kernel(xy, origin, goal, nxt, rows, cols, res, hops, out):  # pragma: no cover
        res = np.float32(res)  # float32 cell arithmetic, as Planner.cell_of and the robot step's kernel
        for b in range(xy.shape[0]):
            r = min(max(int(math.floor(np.float32(xy[b, 1] - origin[b, 1]) / res)), 0), rows - 1)
            c = min(max(int(math.floor(np.float32(xy[b, 0] - origin[b, 0]) / res)), 0), cols - 1)
            gr = min(max(int(math.floor(np.float32(goal[b, 1] - origin[b, 1]) / res)), 0), rows - 1)
            gc = min(max(int(math.floor(np.float32(goal[b, 0] - origin[b, 0]) / res)), 0), cols - 1)
            cell = r * cols + c
            goal_flat = gr * cols + gc
            at_goal = cell == goal_flat
            for h in range(hops):
                cell = nxt[b, cell]
                at_goal = at_goal or cell == goal_flat
                if at_goal:
                    out[b, h, 0] = goal[b, 0]
                    out[b, h, 1] = goal[b, 1]
                else:
                    out[b, h, 0] = origin[b, 0] + ((cell % cols) + 0.5) * res
                    out[b, h, 1] = origin[b, 1] + ((cell // cols) + 0.5) * res

    @njit(cache=True)  # serial: 64 robots take microseconds, less than a parallel launch
    def _robot_step_kernel(
        action,
        previous,
        pose,
        steps,
        local_goal,
        goal,
        clearance_before,
        seg,
        seg_mask,
        circ,
        circ_mask,
        ped_pos,
        ped_radius,
        ped_mask,
        origin,
        lookahead,
        prm,
        o_command,
        o_pose,
        o_steps,
        o_clearance,
        o_flags,
        o_terms,
        o_local_goal,
    ):  # pragma: no cover
        # prm: see robot_step_params (ROBOT_PARAMS). The actions must be finite (NavEnv checks them first).
        v_max, w_max, acc_v, acc_w, dt = prm[_R_V_MAX], prm[_R_W_MAX], prm[_R_ACC_V], prm[_R_ACC_W], prm[_R_DT]
        rad, col_d, goal_tol = prm[_R_RADIUS], prm[_R_COLLISION_DISTANCE], prm[_R_GOAL_TOLERANCE]
        max_steps = prm[_R_MAX_STEPS]
        res = np.float32(prm[_R_PLAN_RESOLUTION])
        rows, cols = int(prm[_R_PLAN_ROWS]), int(prm[_R_PLAN_COLS])
        n_env = action.shape[0]
        for b in range(n_env):
            # robot.action_to_command, robot.rate_limit (commands kept in float32, as stored)
            a_v = min(1.0, max(-1.0, action[b, 0]))
            a_w = min(1.0, max(-1.0, action[b, 1]))
            pv = previous[b, 0]
            pw = previous[b, 1]
            v = np.float32(pv + min(acc_v * dt, max(-acc_v * dt, v_max * (a_v + 1.0) / 2.0 - pv)))
            w = np.float32(pw + min(acc_w * dt, max(-acc_w * dt, w_max * a_w - pw)))
            o_command[b, 0] = v
            o_command[b, 1] = w
            # robot.integrate: exact arc, straight-line limit for |w| < 1e-6, yaw wrapped to [-pi, pi)
            x = pose[b, 0]
            y = pose[b, 1]
            yaw = pose[b, 2]
            yaw_new = yaw + w * dt
            if abs(w) < np.float32(1e-6):
                xn = x + v * dt * math.cos(yaw)
                yn = y + v * dt * math.sin(yaw)
            else:
                xn = x + v / w * (math.sin(yaw_new) - math.sin(yaw))
                yn = y - v / w * (math.cos(yaw_new) - math.cos(yaw))
            yw = (yaw_new + math.pi) % (2.0 * math.pi) - math.pi
            if yw >= math.pi:
                yw -= 2.0 * math.pi
            o_pose[b, 0] = xn
            o_pose[b, 1] = yn
            o_pose[b, 2] = yw
            xn = o_pose[b, 0]  # continue from the stored float32 pose, as the torch path does
            yn = o_pose[b, 1]
            st = steps[b] + 1
            o_steps[b] = st
            # NavEnv._clearance: nearest segment, static circle or pedestrian surface, minus the radius
            best = math.inf
            for k in range(seg.shape[1]):
                if not seg_mask[b, k]:
                    continue
                dx, dy = _seg_offset(xn, yn, seg, b, k)
                d = math.sqrt(dx * dx + dy * dy)
                if d < best:
                    best = d
            for k in range(circ.shape[1]):
                if circ_mask[b, k]:
                    dx = xn - circ[b, k, 0]
                    dy = yn - circ[b, k, 1]
                    best = min(best, math.sqrt(dx * dx + dy * dy) - circ[b, k, 2])
            for k in range(ped_pos.shape[1]):
                if ped_mask[b, k]:
                    dx = ped_pos[b, k, 0] - xn
                    dy = ped_pos[b, k, 1] - yn
                    best = min(best, math.sqrt(dx * dx + dy * dy) - ped_radius[b, k])
            c_after = np.float32(best - rad)
            o_clearance[b] = c_after
            # terminations (NavEnv._step)
            # thresholds compared in float32, as torch compares a float32 tensor with a Python float
            collided = np.float32(c_after + np.float32(rad)) <= np.float32(col_d)
            gx = xn - goal[b, 0]
            gy = yn - goal[b, 1]
            reached = np.float32(math.sqrt(gx * gx + gy * gy)) <= np.float32(goal_tol) and not collided
            timed_out = st >= max_steps and not collided and not reached
            o_flags[0, b] = reached
            o_flags[1, b] = collided
            o_flags[2, b] = timed_out
            # rewards.progress ... rewards.regularization, in NOMINAL_TERMS order
            lx = local_goal[b, 0]
            ly = local_goal[b, 1]
            d_before = math.sqrt((x - lx) ** 2 + (y - ly) ** 2)
            d_after = math.sqrt((xn - lx) ** 2 + (yn - ly) ** 2)
            o_terms[_T_PROGRESS, b] = prm[_R_PROGRESS] * (d_before - d_after)
            o_terms[_T_GOAL, b] = prm[_R_GOAL] if reached else 0.0
            o_terms[_T_COLLISION, b] = prm[_R_COLLISION] if collided else 0.0
            o_terms[_T_TIMEOUT, b] = prm[_R_TIMEOUT] if timed_out else 0.0
            near_range = prm[_R_NEAR_RANGE]
            phi = (near_range - c_after) / (near_range - prm[_R_NEAR_ANCHOR])
            o_terms[_T_NEAR, b] = prm[_R_NEAR] * min(1.0, max(0.0, phi))
            dec = max(clearance_before[b] - c_after, 0.0)
            o_terms[_T_CLOSE, b] = prm[_R_CLOSE] * min(1.0, max(0.0, dec / (prm[_R_CLOSE_SPEED] * dt)))
            o_terms[_T_REG, b] = (
                prm[_R_REG_CONST]
                + prm[_R_REG_TURN] * max(abs(w) - prm[_R_REG_TURN_FREE], 0.0)
                + (prm[_R_REG_SLOW] if v <= np.float32(prm[_R_REG_SLOW_SPEED]) else 0.0)
                + prm[_R_REG_DV] * abs(v - pv) / (prm[_R_REG_DV_SCALE] * dt)
                + prm[_R_REG_DW] * abs(w - pw) / (prm[_R_REG_DW_SCALE] * dt)
            )
            # Planner.local_goal at the new position (cell arithmetic in float32, as in torch)
            c = min(max(int(math.floor(np.float32(np.float32(xn) - origin[b, 0]) / res)), 0), cols - 1)
            r = min(max(int(math.floor(np.float32(np.float32(yn) - origin[b, 1]) / res)), 0), rows - 1)
            gc = min(max(int(math.floor(np.float32(goal[b, 0] - origin[b, 0]) / res)), 0), cols - 1)
            gr = min(max(int(math.floor(np.float32(goal[b, 1] - origin[b, 1]) / res)), 0), rows - 1)
            flat = r * cols + c
            target = lookahead[b, flat]
            if target == gr * cols + gc or flat == gr * cols + gc:
                o_local_goal[b, 0] = goal[b, 0]
                o_local_goal[b, 1] = goal[b, 1]
            else:
                o_local_goal[b, 0] = origin[b, 0] + (np.float32(target % cols) + np.float32(0.5)) * res
                o_local_goal[b, 1] = origin[b, 1] + (np.float32(target // cols) + np.float32(0.5)) * res

    @njit(cache=True, inline="always")
    def _slide(nx, ny, ex, ey, sl):  # pragma: no cover
        """n + slide * max(0, -e.n) * side * t (see pedestrians.static_force_torch)."""
        tx = -ny
        ty = nx
        side = -1.0 if ex * tx + ey * ty < 0 else 1.0
        into = max(0.0, -(ex * nx + ey * ny))
        return nx + sl * into * side * tx, ny + sl * into * side * ty

    @njit(cache=True)
    def _ped_step_kernel(
        first,
        stride,
        pos,
        vel,
        wp,
        dirn,
        timer,
        route,
        route_len,
        speed,
        radius,
        wait,
        mask,
        mode,
        party,
        pause,
        seen,
        traits,
        seg,
        seg_mask,
        circ,
        circ_mask,
        robot,
        robot_v,
        robot_radius,
        prm,
        dt,
        o_pos,
        o_vel,
        o_wp,
        o_dir,
        o_timer,
        o_seen,
    ):  # pragma: no cover
        # prm: see pedestrians.ped_params (PED_PARAMS).
        tau, a_p, b_p = prm[_P_TAU], prm[_P_AGENT_STRENGTH], prm[_P_AGENT_RANGE]
        lam, a_r, b_r = prm[_P_ANISOTROPY], prm[_P_ROBOT_STRENGTH], prm[_P_ROBOT_RANGE]
        a_w, b_w, cap_f = prm[_P_WALL_STRENGTH], prm[_P_WALL_RANGE], prm[_P_MAX_SPEED_FACTOR]
        tol, ev, sl = prm[_P_WAYPOINT_TOLERANCE], prm[_P_EVASION], prm[_P_SLIDE]
        a_a, b_a, cos_fov = prm[_P_ANIMATED_STRENGTH], prm[_P_ANIMATED_RANGE], prm[_P_ANIMATED_COS_HALF_FOV]
        view, delay = prm[_P_ANIMATED_VIEW_RANGE], prm[_P_ANIMATED_DELAY]
        stop_d, cos_stop = prm[_P_ANIMATED_STOP_DISTANCE], prm[_P_ANIMATED_COS_HALF_STOP]
        notice_v = prm[_P_ANIMATED_NOTICE_SPEED]
        has_traits = traits.shape[2] > 0  # per-pedestrian values replace the scalars above (PED_TRAITS)
        n_env, n_ped = pos.shape[0], pos.shape[1]
        n_seg, n_circ = seg.shape[1], circ.shape[1]
        for b in range(first, n_env, stride):  # environments first, first + stride, ... (run_chunked)
            # Per-env segment tables (origin, edge, 1 / |edge|^2: one division per segment, not per query)
            # and each pedestrian's squared distances before its move, which bound the wall projection.
            s_ax = np.empty(n_seg)
            s_ay = np.empty(n_seg)
            s_ex = np.empty(n_seg)
            s_ey = np.empty(n_seg)
            s_inv = np.empty(n_seg)
            for k in range(n_seg):
                s_ax[k] = seg[b, k, 0]
                s_ay[k] = seg[b, k, 1]
                s_ex[k] = seg[b, k, 2] - s_ax[k]
                s_ey[k] = seg[b, k, 3] - s_ay[k]
                s_inv[k] = 1.0 / max(s_ex[k] * s_ex[k] + s_ey[k] * s_ey[k], 1e-9)
            seg_d2 = np.empty(n_seg)
            circ_d = np.empty(n_circ)
            for i in range(n_ped):
                px = pos[b, i, 0]
                py = pos[b, i, 1]
                vx = vel[b, i, 0]
                vy = vel[b, i, 1]
                w_i = wp[b, i]
                d_i = dirn[b, i]
                tm = timer[b, i]
                if not mask[b, i]:
                    o_pos[b, i, 0] = px
                    o_pos[b, i, 1] = py
                    o_vel[b, i, 0] = 0.0
                    o_vel[b, i, 1] = 0.0
                    o_wp[b, i] = w_i
                    o_dir[b, i] = d_i
                    o_timer[b, i] = tm
                    o_seen[b, i] = 0.0
                    continue
                if has_traits:
                    a_a = traits[b, i, _PT_ANIMATED_STRENGTH]
                    b_a = traits[b, i, _PT_ANIMATED_RANGE]
                    cos_fov = traits[b, i, _PT_ANIMATED_COS_HALF_FOV]
                    view = traits[b, i, _PT_ANIMATED_VIEW_RANGE]
                    delay = traits[b, i, _PT_ANIMATED_DELAY]
                    stop_d = traits[b, i, _PT_ANIMATED_STOP_DISTANCE]
                    cos_stop = traits[b, i, _PT_ANIMATED_COS_HALF_STOP]
                    notice_v = traits[b, i, _PT_ANIMATED_NOTICE_SPEED]
                    a_r = traits[b, i, _PT_ROBOT_STRENGTH]
                    b_r = traits[b, i, _PT_ROBOT_RANGE]
                # Waypoint logic (same order as the torch reference).
                tx = route[b, i, w_i, 0] - px
                ty = route[b, i, w_i, 1] - py
                last = route_len[b, i] - 1
                if math.sqrt(tx * tx + ty * ty) < tol:
                    nxt = w_i + d_i
                    if nxt > last or nxt < 0:
                        d_i = -d_i
                        tm = wait[b, i]
                    elif pause[b, i, w_i] > 0:  # an intermediate waypoint with a pause
                        tm = pause[b, i, w_i]
                    else:
                        tm = max(tm - dt, 0.0)
                    w_i = min(max(w_i + d_i, 0), last)
                else:
                    tm = max(tm - dt, 0.0)
                tx = route[b, i, w_i, 0] - px
                ty = route[b, i, w_i, 1] - py
                tn = max(math.sqrt(tx * tx + ty * ty), 1e-6)
                ex = tx / tn
                ey = ty / tn
                sp = math.sqrt(vx * vx + vy * vy)
                if sp > 1e-3:
                    hx = vx / max(sp, 1e-6)
                    hy = vy / max(sp, 1e-6)
                else:
                    hx = ex
                    hy = ey
                # The robot, by behaviour mode; every pedestrian keeps its sight timer (s the robot has been in
                # its forward view), which only the animated use.
                rdx = px - robot[b, 0]
                rdy = py - robot[b, 1]
                rd = max(math.sqrt(rdx * rdx + rdy * rdy), 1e-6)
                rnx = rdx / rd
                rny = rdy / rd
                if sp > _VIEW_SPEED:  # where it walks; slower (stopping, standing): towards its next waypoint
                    in_view = -(hx * rnx + hy * rny) >= cos_fov and rd <= view
                else:
                    in_view = -(ex * rnx + ey * rny) >= cos_fov and rd <= view
                in_view = in_view and robot_v[b] <= notice_v  # noticed only while it moves slowly enough
                sn = seen[b, i] + dt if in_view else 0.0
                o_seen[b, i] = sn
                md = mode[b, i]
                noticed = md == _MODE_ANIMATED and in_view and sn >= delay - 1e-6
                # An animated pedestrian that has noticed the robot on its way ahead stops until it is clear.
                blocked = noticed and rd <= stop_d and -(ex * rnx + ey * rny) >= cos_stop
                v0 = 0.0 if (tm > 0 or blocked) else speed[b, i]
                ax = (v0 * ex - vx) / tau
                ay = (v0 * ey - vy) / tau
                r_i = radius[b, i]
                g_i = party[b, i]
                for j in range(n_ped):
                    if j == i or not mask[b, j] or (g_i >= 0 and party[b, j] == g_i):  # walking groups: no force
                        continue
                    dx = px - pos[b, j, 0]
                    dy = py - pos[b, j, 1]
                    d = max(math.sqrt(dx * dx + dy * dy), 1e-6)
                    nx = dx / d
                    ny = dy / d
                    wgt = lam + (1 - lam) * (1 - (hx * nx + hy * ny)) / 2
                    m = a_p * math.exp((r_i + radius[b, j] - d) / b_p) * wgt
                    ax += m * (nx - ev * ny)
                    ay += m * (ny + ev * nx)
                d, nx, ny = rd, rnx, rny
                a_i, b_i = 0.0, b_r
                if md == _MODE_REACTIVE:
                    a_i = a_r
                elif md == _MODE_ANIMATED:
                    b_i = b_a
                    if noticed:
                        a_i = a_a
                if a_i > 0:
                    wgt = lam + (1 - lam) * (1 - (hx * nx + hy * ny)) / 2
                    m = a_i * math.exp((r_i + robot_radius - d) / b_i) * wgt
                    ax += m * (nx - ev * ny)
                    ay += m * (ny + ev * nx)
                # Obstacle terms below exp(-_FORCE_CUTOFF) of A_w (3 m from a wall at B_w = 0.15 m) are
                # skipped: below float32 resolution of the velocity, and most of this kernel's exp() calls.
                reach = r_i + _FORCE_CUTOFF * b_w
                for k in range(n_seg):
                    if not seg_mask[b, k]:
                        seg_d2[k] = math.inf
                        continue
                    u = min(1.0, max(0.0, ((px - s_ax[k]) * s_ex[k] + (py - s_ay[k]) * s_ey[k]) * s_inv[k]))
                    dx = px - s_ax[k] - u * s_ex[k]
                    dy = py - s_ay[k] - u * s_ey[k]
                    d2 = dx * dx + dy * dy
                    seg_d2[k] = d2
                    if d2 > reach * reach:
                        continue
                    d = max(math.sqrt(d2), 1e-6)
                    m = a_w * math.exp((r_i - d) / b_w)
                    fx, fy = _slide(dx / d, dy / d, ex, ey, sl)
                    ax += m * fx
                    ay += m * fy
                for k in range(n_circ):
                    if not circ_mask[b, k]:
                        circ_d[k] = math.inf
                        continue
                    dx = px - circ[b, k, 0]
                    dy = py - circ[b, k, 1]
                    d = max(math.sqrt(dx * dx + dy * dy), 1e-6)
                    circ_d[k] = d
                    if d - circ[b, k, 2] > reach:
                        continue
                    m = a_w * math.exp((r_i - (d - circ[b, k, 2])) / b_w)
                    fx, fy = _slide(dx / d, dy / d, ex, ey, sl)
                    ax += m * fx
                    ay += m * fy
                vx += dt * ax
                vy += dt * ay
                cap = cap_f * speed[b, i]
                sp = math.sqrt(vx * vx + vy * vy)
                if sp > cap:
                    vx *= cap / max(sp, 1e-6)
                    vy *= cap / max(sp, 1e-6)
                # Hard wall constraint, then the velocity actually realised.
                nx_, ny_ = _push_out_near(
                    px, py, px + dt * vx, py + dt * vy, r_i, b, s_ax, s_ay, s_ex, s_ey, s_inv, seg_d2, circ, circ_d
                )
                o_pos[b, i, 0] = nx_
                o_pos[b, i, 1] = ny_
                o_vel[b, i, 0] = (nx_ - px) / dt
                o_vel[b, i, 1] = (ny_ - py) / dt
                o_wp[b, i] = w_i
                o_dir[b, i] = d_i
                o_timer[b, i] = tm

    @njit(parallel=True, cache=True)
    def _ped_step_parallel(
        chunks,
        pos,
        vel,
        wp,
        dirn,
        timer,
        route,
        route_len,
        speed,
        radius,
        wait,
        mask,
        mode,
        party,
        pause,
        seen,
        traits,
        seg,
        seg_mask,
        circ,
        circ_mask,
        robot,
        robot_v,
        robot_radius,
        prm,
        dt,
        o_pos,
        o_vel,
        o_wp,
        o_dir,
        o_timer,
        o_seen,
    ):  # pragma: no cover
        for t in prange(chunks):
            _ped_step_kernel(
                t,
                chunks,
                pos,
                vel,
                wp,
                dirn,
                timer,
                route,
                route_len,
                speed,
                radius,
                wait,
                mask,
                mode,
                party,
                pause,
                seen,
                traits,
                seg,
                seg_mask,
                circ,
                circ_mask,
                robot,
                robot_v,
                robot_radius,
                prm,
                dt,
                o_pos,
                o_vel,
                o_wp,
                o_dir,
                o_timer,
                o_seen,
            )


def raycast(
    origin: torch.Tensor,  # [B, 2]
    heading: torch.Tensor,  # [B]
    num_beams: int,
    segments: torch.Tensor,
    seg_mask: torch.Tensor,
    circles: torch.Tensor,
    circ_mask: torch.Tensor,
    max_range: float,
) -> torch.Tensor:
    """Uniform 360-degree scan [B, num_beams] (beam i at ``heading + 2 pi i / num_beams``)."""
    dtype = origin.dtype
    o = origin.detach().contiguous().numpy()
    out = np.empty((o.shape[0], num_beams), dtype=np.float64 if dtype == torch.float64 else np.float32)
    cos_rel, sin_rel = _beam_table(num_beams)
    kernel = _raycast_kernel if parallel_chunks(o.shape[0]) else _raycast_serial
    kernel(
        np.ascontiguousarray(o[:, 0]),
        np.ascontiguousarray(o[:, 1]),
        heading.detach().contiguous().numpy(),
        cos_rel,
        sin_rel,
        segments.detach().contiguous().numpy(),
        seg_mask.contiguous().numpy(),
        circles.detach().contiguous().numpy(),
        circ_mask.contiguous().numpy(),
        float(max_range),
        out,
    )
    return torch.from_numpy(out)


@functools.lru_cache(maxsize=8)
def _beam_table(num_beams: int) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of beam i's angle 2 pi i / num_beams relative to the heading (float64)."""
    rel = np.arange(num_beams) * (2.0 * math.pi / num_beams)
    return np.cos(rel), np.sin(rel)


def scan_noise(
    ranges: torch.Tensor,
    noise: torch.Tensor,
    uniform: torch.Tensor,
    noise_std: torch.Tensor,
    dropout: torch.Tensor,
    range_min: float,
    range_max: float,
) -> torch.Tensor:
    """Noisy scan in place of ``ranges`` [B, R] (float32 CPU): see ``NavEnv._scan`` for the torch reference."""
    _scan_noise_kernel(
        _np(ranges), _np(noise), _np(uniform), _np(noise_std), _np(dropout), float(range_min), float(range_max)
    )
    return ranges


def scan_publish(
    origin: torch.Tensor,  # [B, 2] float32
    heading: torch.Tensor,  # [B]
    segments: torch.Tensor,
    seg_mask: torch.Tensor,
    circles: torch.Tensor,
    circ_mask: torch.Tensor,
    max_range: float,
    noise: torch.Tensor,
    uniform: torch.Tensor,
    noise_std: torch.Tensor,
    dropout: torch.Tensor,
    range_min: float,
    out: np.ndarray,  # [B, R] float32, written
    progress: np.ndarray,  # int64, progress[slot] counts the finished rows
    slot: int,
) -> None:
    """:func:`raycast` then :func:`scan_noise` into ``out``, one environment at a time, publishing each
    finished row through ``progress[slot]`` (the GIL is released: see ``dugmr.perception.overlap``)."""
    o = origin.detach().contiguous().numpy()
    cos_rel, sin_rel = _beam_table(out.shape[1])
    _scan_publish_kernel(
        np.ascontiguousarray(o[:, 0]),
        np.ascontiguousarray(o[:, 1]),
        heading.detach().contiguous().numpy(),
        cos_rel,
        sin_rel,
        _np(segments),
        _np(seg_mask),
        _np(circles),
        _np(circ_mask),
        float(max_range),
        _np(noise),
        _np(uniform),
        _np(noise_std),
        _np(dropout),
        float(range_min),
        float(max_range),
        out,
        progress,
        slot,
    )


def selected(backend: str, device: torch.device | str) -> bool:
    """Whether ``backend`` (``auto`` | ``numba`` | ``torch``) runs these kernels for tensors on ``device``:
    ``numba`` always (the caller raises where numba is missing), ``auto`` on CPU when numba is installed."""
    return backend == "numba" or (backend == "auto" and torch.device(device).type == "cpu" and AVAILABLE)


def set_threads(n: int) -> None:
    """Limit numba's worker threads (e.g. to share cores with a collector)."""
    if AVAILABLE:
        numba.set_num_threads(n)


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().contiguous().numpy()


def cell_costs(
    origin: torch.Tensor,
    rows: int,
    cols: int,
    res: float,
    segments: torch.Tensor,
    seg_mask: torch.Tensor,
    circles: torch.Tensor,
    circ_mask: torch.Tensor,
    blocked: float,
    extra: float,
    scale: float,
    blocked_cost: float,
) -> torch.Tensor:
    """Planner cell costs [k, rows, cols] (same formula as :func:`dugmr.sim.planner.cell_costs`)."""
    out = np.empty((origin.shape[0], rows, cols), dtype=np.float32)
    _cell_cost_kernel(
        _np(origin),
        rows,
        cols,
        res,
        _np(segments),
        _np(seg_mask),
        _np(circles),
        _np(circ_mask),
        blocked,
        extra,
        scale,
        blocked_cost,
        out,
    )
    return torch.from_numpy(out)


def plan(cost: torch.Tensor, goal_rc: torch.Tensor, hops: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Dijkstra cost-to-go [k, H, W] and the cell ``hops`` steps down the path [k, H*W] (flat index)."""
    dist, look, _ = plan_tables(cost, goal_rc, hops)
    return dist, look


def local_path(
    xy: torch.Tensor, origin: torch.Tensor, goal: torch.Tensor, nxt: torch.Tensor, size: tuple[int, int], res: float,
    hops: int,
) -> torch.Tensor:
    """:meth:`dugmr.sim.planner.Planner.local_path` in one pass: [B, hops, 2] float32 world points."""
    out = np.empty((xy.shape[0], hops, 2), dtype=np.float32)
    rows, cols = size
    _local_path_kernel(
        _np(xy.float()), _np(origin.float()), _np(goal.float()), _np(nxt), rows, cols, float(res), hops, out
    )
    return torch.from_numpy(out)


def plan_tables(
    cost: torch.Tensor, goal_rc: torch.Tensor, hops: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`plan` and each cell's next cell down the path [k, H*W] (flat index; the goal points to itself)."""
    c = cost.detach().to(torch.float64).contiguous().numpy()
    k, rows, cols = c.shape
    dist = np.empty_like(c)
    look = np.empty((k, rows * cols), dtype=np.int64)
    nxt = np.empty((k, rows * cols), dtype=np.int64)
    _plan_kernel(c, goal_rc.to(torch.int64).contiguous().numpy(), hops, dist, look, nxt)
    return torch.from_numpy(dist).to(cost.dtype), torch.from_numpy(look), torch.from_numpy(nxt)


def ped_step(
    state: dict[str, torch.Tensor], robot_xy: torch.Tensor, robot_radius: float, prm: Any, dt: float
) -> dict[str, torch.Tensor]:
    """Fused social-force step including the wall projection and the behaviour modes; new pos, vel, wp, dir,
    timer and sight-timer (``ped_seen``) tensors."""
    if len(prm) != len(PED_PARAMS):  # numba does not bounds-check: a short parameter list would read garbage
        raise ValueError(f"ped_step needs {len(PED_PARAMS)} parameters (PED_PARAMS), got {len(prm)}")
    pos = state["ped_pos"]
    o_pos = np.empty(tuple(pos.shape), dtype=np.float32)
    o_vel = np.empty_like(o_pos)
    o_wp = np.empty(tuple(pos.shape[:2]), dtype=np.int64)
    o_dir = np.empty_like(o_wp)
    o_timer = np.empty(tuple(pos.shape[:2]), dtype=np.float32)
    o_seen = np.empty_like(o_timer)
    b, p = pos.shape[:2]
    # Worlds always carry the behaviour fields; a state built by hand without them is all reactive, alone,
    # without pauses (the model before they existed).
    mode = state["ped_mode"] if "ped_mode" in state else torch.zeros(b, p, dtype=torch.long)
    party = state["ped_party"] if "ped_party" in state else torch.full((b, p), -1, dtype=torch.long)
    pause = state["ped_pause"] if "ped_pause" in state else torch.zeros(state["ped_route"].shape[:3])
    seen = state["ped_seen"] if "ped_seen" in state else torch.zeros(b, p)
    # per-pedestrian PED_TRAITS values where the world drew them (a zero-width array: the scalars of prm)
    traits = state["ped_traits"] if "ped_traits" in state else torch.zeros(b, p, 0)
    # the robot's executed linear speed (AnimatedConfig.notice_below_speed); 0 for a state without a command
    robot_v = state["command"][:, 0].abs().contiguous() if "command" in state else torch.zeros(b)
    run_chunked(
        _ped_step_kernel,
        _ped_step_parallel,
        pos.shape[0],
        _np(pos),
        _np(state["ped_vel"]),
        _np(state["ped_wp"]),
        _np(state["ped_dir"]),
        _np(state["ped_timer"]),
        _np(state["ped_route"]),
        _np(state["ped_route_len"]),
        _np(state["ped_speed"]),
        _np(state["ped_radius"]),
        _np(state["ped_wait"]),
        _np(state["ped_mask"]),
        _np(mode),
        _np(party),
        _np(pause),
        _np(seen),
        _np(traits),
        _np(state["segments"]),
        _np(state["seg_mask"]),
        _np(state["circles"]),
        _np(state["circ_mask"]),
        _np(robot_xy),
        _np(robot_v),
        robot_radius,
        np.asarray(prm, dtype=np.float64),  # no copy when already a float64 array
        dt,
        o_pos,
        o_vel,
        o_wp,
        o_dir,
        o_timer,
        o_seen,
    )
    return {
        "ped_pos": torch.from_numpy(o_pos),
        "ped_vel": torch.from_numpy(o_vel),
        "ped_wp": torch.from_numpy(o_wp),
        "ped_dir": torch.from_numpy(o_dir),
        "ped_timer": torch.from_numpy(o_timer),
        "ped_seen": torch.from_numpy(o_seen),
    }


def robot_step(state: dict[str, torch.Tensor], action: torch.Tensor, prm: np.ndarray) -> dict[str, torch.Tensor]:
    """Fused robot step on CPU float32 state: command, pose, clearance, terminations, the nominal reward terms
    (``terms`` [len(NOMINAL_TERMS), B], rows in NOMINAL_TERMS order) and the new local goal, computed as in
    ``NavEnv._step`` (the torch reference). ``prm`` from :func:`robot_step_params`; ``action`` must be finite
    (the caller checks)."""
    if len(prm) != len(ROBOT_PARAMS):  # numba does not bounds-check: a short parameter list would read garbage
        raise ValueError(f"robot_step needs {len(ROBOT_PARAMS)} parameters (ROBOT_PARAMS), got {len(prm)}")
    b = action.shape[0]
    out = {
        "command": np.empty((b, 2), dtype=np.float32),
        "pose": np.empty((b, 3), dtype=np.float32),
        "steps": np.empty(b, dtype=np.int64),
        "clearance": np.empty(b, dtype=np.float32),
        "flags": np.empty((3, b), dtype=np.bool_),
        "terms": np.empty((len(NOMINAL_TERMS), b), dtype=np.float32),  # rows: NOMINAL_TERMS
        "local_goal_w": np.empty((b, 2), dtype=np.float32),
    }
    _robot_step_kernel(
        _np(action.float()),
        _np(state["command"]),
        _np(state["pose"]),
        _np(state["steps"]),
        _np(state["local_goal_w"]),
        _np(state["goal"]),
        _np(state["clearance"]),
        _np(state["segments"]),
        _np(state["seg_mask"]),
        _np(state["circles"]),
        _np(state["circ_mask"]),
        _np(state["ped_pos"]),
        _np(state["ped_radius"]),
        _np(state["ped_mask"]),
        _np(state["origin"]),
        _np(state["plan_lookahead"]),
        prm,
        *out.values(),
    )
    return {key: torch.from_numpy(v) for key, v in out.items()}


def robot_step_params(cfg: Any) -> np.ndarray:
    """The constants of :func:`robot_step` from an ``EnvConfig`` (robot, terminations, reward, planner), in
    ``ROBOT_PARAMS`` order; every ``RewardConfig`` field has the slot of its name."""
    r, pl = cfg.robot, cfg.planner
    values = {
        "v_max": r.v_max,
        "w_max": r.w_max,
        "acc_v": r.acc_v,
        "acc_w": r.acc_w,
        "dt": cfg.dt,
        "radius": r.radius,
        "collision_distance": cfg.collision_distance,
        "goal_tolerance": cfg.goal_tolerance,
        "max_steps": cfg.max_steps,
        "plan_resolution": pl.resolution,
        "plan_rows": pl.size[0],
        "plan_cols": pl.size[1],
    }
    reward = {f.name: getattr(cfg.reward, f.name) for f in dataclasses.fields(cfg.reward)}
    return pack_params(ROBOT_PARAMS, dict(**values, **reward), "robot_step_params")  # dict(): no name twice
