"""Compiled CPU kernels (numba, ``parallel=True`` over environments).

Two hot spots of the simulator run here when numba is installed and tensors live on the CPU:

* :func:`raycast`: the LiDAR. Instead of testing every beam against every primitive (``B*R*(S+C)``), each
  segment or circle is tested only against the beams inside the angular interval it subtends from the
  sensor, widened by one beam on each side; primitives beyond the maximum range are skipped. The result
  equals :func:`dugmr.sim.geometry.raycast_torch` (tested on random scenes).
* :func:`plan`: the planner's cost-to-go field by Dijkstra (binary heap) and the look-ahead table; equal
  to the Jacobi relaxation in :mod:`dugmr.sim.planner` (same 8-connected graph, same fixed point).
* :func:`cell_costs`, :func:`ped_step`, :func:`push_out`: planner costs, the fused social-force step and
  the wall projection of pedestrians, equal to their torch references.

Tensors are shared with numpy without copies.
"""

from __future__ import annotations

import math

import numpy as np
import torch

try:  # numba is a declared dependency, but the torch path must keep working without it.
    import numba
    from numba import njit, prange

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    AVAILABLE = False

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

    @njit(parallel=True, cache=True)
    def _raycast_kernel(ox, oy, heading, num_beams, seg, seg_mask, circ, circ_mask, max_range, out):  # pragma: no cover
        n_env = ox.shape[0]
        dth = 2.0 * math.pi / num_beams
        for b in prange(n_env):
            ch = math.cos(heading[b])
            sh = math.sin(heading[b])
            dxs = np.empty(num_beams)
            dys = np.empty(num_beams)
            for i in range(num_beams):
                ci = math.cos(i * dth)
                si = math.sin(i * dth)
                dxs[i] = ci * ch - si * sh
                dys[i] = si * ch + ci * sh
                out[b, i] = math.inf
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
                for k in range(n):
                    i = (i0 + k) % num_beams
                    dx = dxs[i]
                    dy = dys[i]
                    denom = dx * ey - dy * ex
                    if abs(denom) <= 1e-9:
                        continue
                    t = (x1 * ey - y1 * ex) / denom
                    u = (x1 * dy - y1 * dx) / denom
                    if t >= 0.0 and u >= 0.0 and u <= 1.0 and t < out[b, i]:
                        out[b, i] = t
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
                        out[b, i] = 0.0
                    continue
                half = math.asin(min(1.0, r / d))
                lo = math.atan2(cy, cx) - heading[b] - half
                i0 = int(math.floor(lo / dth)) - 1
                n = int(math.ceil(2.0 * half / dth)) + 3
                if n > num_beams:
                    n = num_beams
                for k in range(n):
                    i = (i0 + k) % num_beams
                    bb = -(dxs[i] * cx + dys[i] * cy)
                    disc = bb * bb - cc
                    if disc < 0.0:
                        continue
                    sq = math.sqrt(disc)
                    t = -bb - sq
                    if -bb + sq >= 0.0 and t < out[b, i]:
                        out[b, i] = max(t, 0.0)
            for i in range(num_beams):
                if out[b, i] > max_range:
                    out[b, i] = math.inf

    @njit(parallel=True, cache=True)
    def _cell_cost_kernel(
        origin, rows, cols, res, seg, seg_mask, circ, circ_mask, blocked, extra, scale, blocked_cost, out
    ):  # pragma: no cover
        n_env = origin.shape[0]
        for b in prange(n_env):
            for r in range(rows):
                py = origin[b, 1] + (r + 0.5) * res
                for c in range(cols):
                    px = origin[b, 0] + (c + 0.5) * res
                    best = math.inf
                    for s in range(seg.shape[1]):
                        if not seg_mask[b, s]:
                            continue
                        dx, dy = _seg_offset(px, py, seg, b, s)
                        d = math.sqrt(dx * dx + dy * dy)
                        if d < best:
                            best = d
                    for k in range(circ.shape[1]):
                        if not circ_mask[b, k]:
                            continue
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
    def _push_out_one(px, py, r, b, seg, seg_mask, circ, circ_mask, passes):  # pragma: no cover
        for _ in range(passes):
            sx = 0.0
            sy = 0.0
            for s in range(seg.shape[1]):
                if not seg_mask[b, s]:
                    continue
                dx, dy = _seg_offset(px, py, seg, b, s)
                d = math.sqrt(dx * dx + dy * dy)
                if d < r:
                    f = (r - d) / max(d, 1e-6)
                    sx += f * dx
                    sy += f * dy
            px += sx
            py += sy
            sx = 0.0
            sy = 0.0
            for k in range(circ.shape[1]):
                if not circ_mask[b, k]:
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

    @njit(parallel=True, cache=True)
    def _push_out_kernel(pos, radius, seg, seg_mask, circ, circ_mask, passes, out):  # pragma: no cover
        n_env, n_ped = pos.shape[0], pos.shape[1]
        for b in prange(n_env):
            for i in range(n_ped):
                px, py = _push_out_one(
                    pos[b, i, 0], pos[b, i, 1], radius[b, i], b, seg, seg_mask, circ, circ_mask, passes
                )
                out[b, i, 0] = px
                out[b, i, 1] = py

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
    def _plan_kernel(cost, goal_rc, hops, dist, lookahead):  # pragma: no cover
        n_env, rows, cols = cost.shape
        n = rows * cols
        sq2 = math.sqrt(2.0)
        for b in prange(n_env):
            _dijkstra_one(cost[b], goal_rc[b, 0], goal_rc[b, 1], dist[b])
            nxt = np.empty(n, dtype=np.int64)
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

    @njit(cache=True, inline="always")
    def _slide(nx, ny, ex, ey, sl):  # pragma: no cover
        """n + slide * max(0, -e.n) * side * t (see pedestrians.static_force_torch)."""
        tx = -ny
        ty = nx
        side = -1.0 if ex * tx + ey * ty < 0 else 1.0
        into = max(0.0, -(ex * nx + ey * ny))
        return nx + sl * into * side * tx, ny + sl * into * side * ty

    @njit(parallel=True, cache=True)
    def _ped_step_kernel(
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
        seg,
        seg_mask,
        circ,
        circ_mask,
        robot,
        robot_radius,
        prm,
        dt,
        o_pos,
        o_vel,
        o_wp,
        o_dir,
        o_timer,
    ):  # pragma: no cover
        # prm: tau, A, B, lambda, A_r, A_w, B_w, max_speed_factor, waypoint_tolerance, evasion, slide
        tau, a_p, b_p, lam, a_r = prm[0], prm[1], prm[2], prm[3], prm[4]
        a_w, b_w, cap_f, tol, ev, sl, b_r = prm[5], prm[6], prm[7], prm[8], prm[9], prm[10], prm[11]
        n_env, n_ped = pos.shape[0], pos.shape[1]
        for b in prange(n_env):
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
                    continue
                # Waypoint logic (same order as the torch reference).
                tx = route[b, i, w_i, 0] - px
                ty = route[b, i, w_i, 1] - py
                last = route_len[b, i] - 1
                if math.sqrt(tx * tx + ty * ty) < tol:
                    nxt = w_i + d_i
                    if nxt > last or nxt < 0:
                        d_i = -d_i
                        tm = wait[b, i]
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
                v0 = 0.0 if tm > 0 else speed[b, i]
                ax = (v0 * ex - vx) / tau
                ay = (v0 * ey - vy) / tau
                sp = math.sqrt(vx * vx + vy * vy)
                if sp > 1e-3:
                    hx = vx / max(sp, 1e-6)
                    hy = vy / max(sp, 1e-6)
                else:
                    hx = ex
                    hy = ey
                r_i = radius[b, i]
                for j in range(n_ped):
                    if j == i or not mask[b, j]:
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
                if a_r > 0:
                    dx = px - robot[b, 0]
                    dy = py - robot[b, 1]
                    d = max(math.sqrt(dx * dx + dy * dy), 1e-6)
                    nx = dx / d
                    ny = dy / d
                    wgt = lam + (1 - lam) * (1 - (hx * nx + hy * ny)) / 2
                    m = a_r * math.exp((r_i + robot_radius - d) / b_r) * wgt
                    ax += m * (nx - ev * ny)
                    ay += m * (ny + ev * nx)
                for k in range(seg.shape[1]):
                    if not seg_mask[b, k]:
                        continue
                    dx, dy = _seg_offset(px, py, seg, b, k)
                    d = max(math.sqrt(dx * dx + dy * dy), 1e-6)
                    m = a_w * math.exp((r_i - d) / b_w)
                    fx, fy = _slide(dx / d, dy / d, ex, ey, sl)
                    ax += m * fx
                    ay += m * fy
                for k in range(circ.shape[1]):
                    if not circ_mask[b, k]:
                        continue
                    dx = px - circ[b, k, 0]
                    dy = py - circ[b, k, 1]
                    d = max(math.sqrt(dx * dx + dy * dy), 1e-6)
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
                nx_, ny_ = _push_out_one(px + dt * vx, py + dt * vy, r_i, b, seg, seg_mask, circ, circ_mask, 2)
                o_pos[b, i, 0] = nx_
                o_pos[b, i, 1] = ny_
                o_vel[b, i, 0] = (nx_ - px) / dt
                o_vel[b, i, 1] = (ny_ - py) / dt
                o_wp[b, i] = w_i
                o_dir[b, i] = d_i
                o_timer[b, i] = tm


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
    _raycast_kernel(
        np.ascontiguousarray(o[:, 0]),
        np.ascontiguousarray(o[:, 1]),
        heading.detach().contiguous().numpy(),
        num_beams,
        segments.detach().contiguous().numpy(),
        seg_mask.contiguous().numpy(),
        circles.detach().contiguous().numpy(),
        circ_mask.contiguous().numpy(),
        float(max_range),
        out,
    )
    return torch.from_numpy(out)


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


def push_out(
    pos: torch.Tensor,
    radius: torch.Tensor,
    segments: torch.Tensor,
    seg_mask: torch.Tensor,
    circles: torch.Tensor,
    circ_mask: torch.Tensor,
    passes: int = 2,
) -> torch.Tensor:
    """Positions [B, P, 2] projected out of walls and static circles (``passes`` rounds)."""
    out = np.empty(tuple(pos.shape), dtype=np.float32)
    _push_out_kernel(_np(pos), _np(radius), _np(segments), _np(seg_mask), _np(circles), _np(circ_mask), passes, out)
    return torch.from_numpy(out)


def plan(cost: torch.Tensor, goal_rc: torch.Tensor, hops: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Dijkstra cost-to-go [k, H, W] and the cell ``hops`` steps down the path [k, H*W] (flat index)."""
    c = cost.detach().to(torch.float64).contiguous().numpy()
    k, rows, cols = c.shape
    dist = np.empty_like(c)
    look = np.empty((k, rows * cols), dtype=np.int64)
    _plan_kernel(c, goal_rc.to(torch.int64).contiguous().numpy(), hops, dist, look)
    return torch.from_numpy(dist).to(cost.dtype), torch.from_numpy(look)


def ped_step(
    state: dict[str, torch.Tensor], robot_xy: torch.Tensor, robot_radius: float, prm: list[float], dt: float
) -> dict[str, torch.Tensor]:
    """Fused social-force step including the wall projection; new pos, vel, wp, dir, timer tensors."""
    if len(prm) != 12:  # numba does not bounds-check: a short parameter list would read garbage
        raise ValueError(f"ped_step needs 12 parameters, got {len(prm)}")
    pos = state["ped_pos"]
    o_pos = np.empty(tuple(pos.shape), dtype=np.float32)
    o_vel = np.empty_like(o_pos)
    o_wp = np.empty(tuple(pos.shape[:2]), dtype=np.int64)
    o_dir = np.empty_like(o_wp)
    o_timer = np.empty(tuple(pos.shape[:2]), dtype=np.float32)
    _ped_step_kernel(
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
        _np(state["segments"]),
        _np(state["seg_mask"]),
        _np(state["circles"]),
        _np(state["circ_mask"]),
        _np(robot_xy),
        robot_radius,
        np.asarray(prm, dtype=np.float64),
        dt,
        o_pos,
        o_vel,
        o_wp,
        o_dir,
        o_timer,
    )
    return {
        "ped_pos": torch.from_numpy(o_pos),
        "ped_vel": torch.from_numpy(o_vel),
        "ped_wp": torch.from_numpy(o_wp),
        "ped_dir": torch.from_numpy(o_dir),
        "ped_timer": torch.from_numpy(o_timer),
    }
