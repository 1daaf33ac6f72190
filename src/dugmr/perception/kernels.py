"""Numba kernel of one full tracking step (clustering, prediction, greedy association, update, life cycle,
robot-frame outputs) for CPU tensors.

It computes exactly what :func:`dugmr.perception.tracking.step_torch` followed by
:func:`dugmr.perception.tracking.robot_frame_outputs` computes, one environment per iteration (tested
against them on simulator rollouts); the torch functions stay the definition and the path for other devices.
The batched torch step costs a few hundred small tensor ops (~3 ms at B=16 on one core); here one
environment with a 360-beam scan costs several microseconds (docs/benchmarks.md has the measured cost).

The kernel steps a strided slice of the batch; with more than one numba thread (the OpenMP layer, see
``dugmr._numba``), ``_step_parallel`` runs one slice per thread, each with its own scratch buffers, so the
result is the serial one bit for bit.

The state arrays (numpy views of :class:`~dugmr.perception.tracking.TrackState`) are updated in place.

The optional overlapped tracker (:mod:`dugmr.perception.overlap`) runs :func:`_step_env` on a helper thread;
its kernels live in that subpackage, cached with this file among their dependencies.
"""

from __future__ import annotations

import math
import sys
from typing import TYPE_CHECKING

import numpy as np
import torch

from dugmr._numba import pack_params, run_chunked
from dugmr.perception import clustering

if TYPE_CHECKING:
    from dugmr.perception.config import TrackerConfig
    from dugmr.perception.tracking import Model, TrackState

try:  # numba is a declared dependency, but the torch path must keep working without it.
    from numba import njit, prange

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    AVAILABLE = False

# Layout of the float parameter vector (see params()).
_F_NAMES = (
    "range_max", "lambda", "sigma_r", "min_break", "min_width", "max_width", "straight_abs", "straight_rel",
    "radius_min", "radius_max", "meas_std", "meas_std_per_m", "init_pos_std", "init_vel_std", "gate_chi2",
    "gate_max_dist", "birth_min_dist", "moving_dist", "moving_speed", "moving_chi2", "dt", "straight_min_width",
    "motion_grace", "fit_radius", "map_res", "map_fraction", "split_min_width", "split_max_width", "split_prom",
    "split_window", "split_reach", "split_min_piece", "split_part", "split_round", "reacquire_dist",
    "hidden_gate_dist", "bias_var", "stitch_growth", "stitch_max_dist",
    "stitch_max_dv",
)
_I_NAMES = (
    "max_gap_beams", "min_points", "max_points", "max_clusters", "birth_hits", "max_misses", "require_motion",
    "fit_iters", "map_on", "map_size", "map_keep", "map_persist", "map_gap", "unproven_max_misses",
    "report_max_misses", "reacquire_keep_vel",
)
# Indices into the parameter vectors, each the upper-case name of its slot (module constants: numba folds them
# into the kernel; tests/test_kernel_params.py checks them against the names).
(_RANGE_MAX, _LAMBDA, _SIGMA_R, _MIN_BREAK, _MIN_WIDTH, _MAX_WIDTH, _STRAIGHT_ABS, _STRAIGHT_REL, _RADIUS_MIN,
 _RADIUS_MAX, _MEAS_STD, _MEAS_STD_PER_M, _INIT_POS_STD, _INIT_VEL_STD, _GATE_CHI2, _GATE_MAX_DIST,
 _BIRTH_MIN_DIST, _MOVING_DIST, _MOVING_SPEED, _MOVING_CHI2, _DT, _STRAIGHT_MIN_WIDTH, _MOTION_GRACE,
 _FIT_RADIUS, _MAP_RES, _MAP_FRACTION, _SPLIT_MIN_WIDTH, _SPLIT_MAX_WIDTH, _SPLIT_PROM, _SPLIT_WINDOW, _SPLIT_REACH,
 _SPLIT_MIN_PIECE, _SPLIT_PART, _SPLIT_ROUND, _REACQUIRE_DIST, _HIDDEN_GATE_DIST, _BIAS_VAR, _STITCH_GROWTH,
 _STITCH_MAX_DIST, _STITCH_MAX_DV) = range(
    len(_F_NAMES)
)
(_MAX_GAP_BEAMS, _MIN_POINTS, _MAX_POINTS, _MAX_CLUSTERS, _BIRTH_HITS, _MAX_MISSES, _REQUIRE_MOTION, _FIT_ITERS,
 _MAP_ON, _MAP_SIZE, _MAP_KEEP, _MAP_PERSIST, _MAP_GAP, _UNPROVEN_MAX_MISSES, _REPORT_MAX_MISSES,
 _REACQUIRE_KEEP_VEL) = range(
    len(_I_NAMES)
)


def params(cfg: TrackerConfig) -> tuple[np.ndarray, np.ndarray]:
    """The configuration as the kernel's float64 and int64 parameter vectors."""
    c, k, a, sm = cfg.clustering, cfg.kalman, cfg.association, cfg.static_map
    fv = {
        "range_max": cfg.range_max, "lambda": math.radians(c.lambda_deg), "sigma_r": c.sigma_r,
        "min_break": c.min_break, "min_width": c.min_width, "max_width": c.max_width,
        "straight_abs": c.straight_abs, "straight_rel": c.straight_rel, "radius_min": c.radius_min,
        "radius_max": c.radius_max, "meas_std": k.meas_std, "meas_std_per_m": k.meas_std_per_m,
        "init_pos_std": k.init_pos_std, "init_vel_std": k.init_vel_std, "gate_chi2": a.gate_chi2,
        "gate_max_dist": a.gate_max_dist, "birth_min_dist": a.birth_min_dist, "moving_dist": a.moving_dist,
        "moving_speed": a.moving_speed, "moving_chi2": a.moving_chi2, "dt": cfg.dt,
        "straight_min_width": c.straight_min_width, "motion_grace": a.motion_grace, "fit_radius": c.fit_radius,
        "map_res": sm.resolution, "map_fraction": sm.fraction, "split_min_width": c.split_min_width,
        "split_max_width": c.split_max_width, "split_prom": c.split_prominence, "split_window": c.split_window,
        "split_reach": c.split_reach, "split_min_piece": c.split_min_piece, "split_part": c.split_part_width,
        "split_round": c.split_round_ratio, "reacquire_dist": a.reacquire_dist,
        "hidden_gate_dist": a.hidden_gate_max_dist,
        "bias_var": k.centre_bias_std**2, "stitch_growth": a.stitch_growth, "stitch_max_dist": a.stitch_max_dist,
        "stitch_max_dv": a.stitch_max_dv,
    }
    iv = {
        "max_gap_beams": c.max_gap_beams, "min_points": c.min_points, "max_points": c.max_points,
        "max_clusters": cfg.max_clusters, "birth_hits": a.birth_hits, "max_misses": a.max_misses,
        "require_motion": int(a.require_motion), "fit_iters": c.fit_iters, "map_on": int(sm.enabled),
        "map_size": sm.size, "map_keep": round(sm.keep / cfg.dt), "map_persist": round(sm.persist / cfg.dt),
        "map_gap": round(sm.gap / cfg.dt), "unproven_max_misses": a.unproven_max_misses,
        "report_max_misses": a.report_max_misses, "reacquire_keep_vel": int(a.reacquire_keep_velocity),
    }
    fp = pack_params(_F_NAMES, fv, "tracker params (float)")
    return fp, pack_params(_I_NAMES, iv, "tracker params (int)", np.int64)


# Added to cell coordinates before truncation so that truncation is floor() (the tracking module's constant).
_CELL_OFFSET = float(2**20)
# The float32 output block (output_blocks): per slot, mean [4], cov [4, 4], age [1], mean_odom [4], each
# field contiguous over all B x M slots; these are the fields' offsets in floats per slot.
_F_MEAN, _F_COV, _F_AGE, _F_ODOM, _F_SLOT = 0, 4, 20, 21, 25
_NEVER = -(2**30)  # tracking._NEVER
_MAX_MODELS = 4  # the IMM's models at most (tracking.model_set: quiet, manoeuvre, two turns)

if AVAILABLE:

    @njit(cache=True, inline="always")
    def _starts(j, q, gap, rng, px, py, factors, max_gap, sigma_r, min_break):  # pragma: no cover
        """Beam ``j`` starts a cluster: its predecessor ``q`` is ``gap`` beams back and not linked to it."""
        if gap > max_gap + 1:
            return True
        thr = max(min(rng[j], rng[q]) * factors[gap] + 3 * sigma_r, min_break)
        dx = px[j] - px[q]
        dy = py[j] - py[q]
        return dx * dx + dy * dy > thr * thr

    _split_marks = njit(cache=True)(clustering.split_marks)

    @njit(cache=True)
    def _piece(  # pragma: no cover
        members, lo, hi, px, py, flag, min_pts, max_pts, min_w, max_w, s_minw, s_rel, s_abs, rad_min, rad_max,
        rho, fit_iters, f_x, f_y, f_r, f_fr, f_fl, ncl,
    ):
        """Filters and centre of the cluster ``members[lo:hi]``; returns ``ncl`` plus one when it is kept."""
        cnt = hi - lo
        ax = px[members[lo]]
        ay = py[members[lo]]
        ex = px[members[hi - 1]] - ax
        ey = py[members[hi - 1]] - ay
        w = math.sqrt(ex * ex + ey * ey)
        if not (cnt >= min_pts and cnt <= max_pts and w >= min_w and w <= max_w):
            return ncl
        if w >= s_minw:  # the curvature test, only where it applies (walls skip it)
            bend = 0.0
            for t in range(lo, hi):
                j = members[t]
                qx = px[j] - ax
                qy = py[j] - ay
                if w > 1e-9:
                    dv = abs(qx * ey - qy * ex) / max(w, 1e-9)
                else:
                    dv = math.sqrt(qx * qx + qy * qy)
                bend = max(bend, dv)
            if not bend >= max(s_rel * w, s_abs):
                return ncl
        sx = 0.0
        sy = 0.0
        nf = 0.0
        for t in range(lo, hi):
            j = members[t]
            sx += px[j]
            sy += py[j]
            if flag[j]:
                nf += 1.0
        nc = max(cnt, 1.0)
        cx = sx / nc
        cy = sy / nc
        cr = max(math.sqrt(cx * cx + cy * cy), 1e-9)
        push = (math.pi / 4) * min(max(w / 2, rad_min), rad_max)
        cx = cx + push * cx / cr
        cy = cy + push * cy / cr
        f_r[ncl] = math.sqrt(cx * cx + cy * cy)  # the first guess orders the clusters
        # Fixed-radius circle fit (clustering.fit_circles).
        gx0 = cx
        gy0 = cy
        for _ in range(fit_iters):
            hxx = 0.0
            hxy = 0.0
            hyy = 0.0
            gx = 0.0
            gy = 0.0
            for t in range(lo, hi):
                j = members[t]
                dx = px[j] - cx
                dy = py[j] - cy
                nrm = max(math.sqrt(dx * dx + dy * dy), 1e-9)
                ux = dx / nrm
                uy = dy / nrm
                res = nrm - rho
                hxx += ux * ux
                hxy += ux * uy
                hyy += uy * uy
                gx += ux * res
                gy += uy * res
            hxx += 1e-6
            hyy += 1e-6
            det = hxx * hyy - hxy * hxy
            cx = cx + (hyy * gx - hxy * gy) / det
            cy = cy + (hxx * gy - hxy * gx) / det
        mx = gx0 - cx
        my = gy0 - cy
        if not (math.sqrt(mx * mx + my * my) <= rho):  # diverged (or NaN): keep the guess
            cx = gx0
            cy = gy0
        f_x[ncl] = cx
        f_y[ncl] = cy
        f_fr[ncl] = math.sqrt(cx * cx + cy * cy)
        f_fl[ncl] = nf / nc
        return ncl + 1

    @njit(cache=True)
    def _cluster_one(  # pragma: no cover
        scan, cos, sin, factors, fp, ip, c_x, c_y, c_rng, c_frac, c_valid, wf, wb, wi,
        pose, cyaw, syaw, now, smap,
    ):
        """Static-map update and clusters of one scan into the K slots ``c_*`` (nearest first).

        Returns the number of clusters kept. ``c_frac`` receives the fraction of each kept cluster's returns
        in cells flagged static. ``wf`` [8, R] float, ``wb`` [2, R] bool and ``wi`` [5, R + 1] int are scratch
        buffers (allocated once per batch, not per scan).

        Four passes over the beams, each with little branching (a mispredicted branch per beam cost more
        than the arithmetic): returns; static map and predecessors; cluster starts, listed; then each
        cluster from its start to the next, where only the ones that pass the count and width filters are
        walked beam by beam (walls, most of a scan, are rejected from their end points alone).
        """
        r = scan.shape[0]
        range_max, sigma_r, min_break = fp[_RANGE_MAX], fp[_SIGMA_R], fp[_MIN_BREAK]
        min_w, max_w, s_abs, s_rel = fp[_MIN_WIDTH], fp[_MAX_WIDTH], fp[_STRAIGHT_ABS], fp[_STRAIGHT_REL]
        rad_min, rad_max, s_minw = fp[_RADIUS_MIN], fp[_RADIUS_MAX], fp[_STRAIGHT_MIN_WIDTH]
        rho, fit_iters = fp[_FIT_RADIUS], ip[_FIT_ITERS]
        max_gap, min_pts, max_pts, kmax = ip[_MAX_GAP_BEAMS], ip[_MIN_POINTS], ip[_MAX_POINTS], ip[_MAX_CLUSTERS]
        g, keep_steps, persist_steps, gap_steps = ip[_MAP_SIZE], ip[_MAP_KEEP], ip[_MAP_PERSIST], ip[_MAP_GAP]
        inv_res = 1.0 / fp[_MAP_RES]
        split_min, split_max = fp[_SPLIT_MIN_WIDTH], fp[_SPLIT_MAX_WIDTH]
        split_fmax = fp[_MAP_FRACTION] if ip[_MAP_ON] != 0 else 1.0
        dphi = 2 * math.pi / r
        valid = wb[0]
        flag = wb[1]
        px = wf[0]
        py = wf[1]
        rng = wf[2]
        f_x = wf[3]
        f_y = wf[4]
        f_r = wf[5]
        f_fr = wf[6]
        f_fl = wf[7]
        pred = wi[0]  # the last valid beam before each beam (-1 before the first valid one)
        n_before = wi[1]  # valid beams before each beam; [R] holds the total
        starts = wi[2]  # cluster starts in scan order, from index 1 (index 0 takes the first valid beam)
        order = wi[3]
        members = wi[4]  # the valid beams of the cluster at hand, in scan order from its start
        ox = np.float64(pose[0])
        oy = np.float64(pose[1])
        for k in range(c_valid.shape[0]):
            c_valid[k] = False
            c_x[k] = 0.0
            c_y[k] = 0.0
            c_rng[k] = math.inf
            c_frac[k] = 0.0
        for j in range(r):  # returns: branch-free, so this loop vectorises
            v = np.float64(scan[j])
            ok = v > 0.0 and v <= range_max  # False for NaN and inf as well
            valid[j] = ok
            flag[j] = False
            rng[j] = v if ok else 0.0
            px[j] = v * cos[j] if ok else 0.0
            py[j] = v * sin[j] if ok else 0.0
        j_first = -1
        lastv = -1
        nv = 0
        for j in range(r):
            pred[j] = lastv
            n_before[j] = nv
            if not valid[j]:
                continue
            nv += 1
            if lastv < 0:
                j_first = j
            lastv = j
            qx = px[j]
            qy = py[j]
            # Static map (tracking.update_static_map): the return stamps its cell.
            wx = ox + cyaw * qx - syaw * qy
            wy = oy + syaw * qx + cyaw * qy
            # floor() by truncation after a positive offset that is a multiple of g (as the reference does)
            ix = np.int64(wx * inv_res + _CELL_OFFSET) & (g - 1)
            iy = np.int64(wy * inv_res + _CELL_OFFSET) & (g - 1)
            cell = iy * g + ix
            # smap[cell] = (first of the run, last, last while proven); indexed, not sliced (a view per beam
            # cost more than the rest of the stamp)
            if now - smap[cell, 1] > gap_steps:
                smap[cell, 0] = now
            smap[cell, 1] = now
            if now - smap[cell, 0] >= persist_steps:
                smap[cell, 2] = now
            flag[j] = now - smap[cell, 2] <= keep_steps
        n_before[r] = nv
        if j_first < 0:
            return 0
        # A valid beam starts a cluster unless it is linked to its predecessor. Branch-free: every beam
        # writes its index and only starts advance the count. The first valid beam's predecessor is the
        # last one (the scan is a ring), settled after the loop.
        lim = max_gap + 1
        n_start = 0
        for j in range(r):
            q = pred[j]
            qq = q if q >= 0 else j
            gap = j - qq
            thr = max(min(rng[j], rng[qq]) * factors[min(gap, lim)] + 3 * sigma_r, min_break)
            dx = px[j] - px[qq]
            dy = py[j] - py[qq]
            s = valid[j] & (q >= 0) & ((gap > lim) | (dx * dx + dy * dy > thr * thr))
            starts[1 + n_start] = j
            n_start += s
        base = 1
        if _starts(j_first, lastv, j_first + r - lastv, rng, px, py, factors, max_gap, sigma_r, min_break):
            base = 0
        elif n_start == 0:
            base = 0  # a ring with no break is one cluster starting at its first valid beam
        starts[0] = j_first
        n = n_start + 1 - base
        # Each cluster runs from its start to the next start (the last one round the ring to the first).
        # Sums run in scan order from the cluster's start, as the reference's scatter_add does.
        ncl = 0
        for c in range(n):
            s = starts[base + c]
            if c + 1 < n:
                e = starts[base + c + 1]
                cnt = n_before[e] - n_before[s]
                last = pred[e]
            else:
                e = starts[base] + r
                cnt = n_before[r] - n_before[s] + n_before[starts[base]]
                last = pred[starts[base]] if starts[base] > j_first else lastv
            ex = px[last] - px[s]
            ey = py[last] - py[s]
            w = math.sqrt(ex * ex + ey * ey)
            if not (cnt >= min_pts and cnt <= max_pts):
                continue
            wide = w > split_min and w <= split_max
            if not (wide or (w >= min_w and w <= max_w)):
                continue
            nm = 0
            ax = px[s]
            ay = py[s]
            bend = 0.0
            wd = max(w, 1e-9)  # members[0] is s, a valid beam; the bend as clustering._bends computes it
            for o in range(s, e):  # round the ring, skipping the invalid beams a cluster may bridge
                j = o if o < r else o - r
                if valid[j]:
                    members[nm] = j
                    nm += 1
                    bend = max(bend, abs((px[j] - ax) * ey - (py[j] - ay) * ex) / wd)
            n_cut = 0
            if wide:  # straight (a wall, a box face): nothing to cut (clustering._bends)
                wide = bend >= s_abs
            if wide:  # a group's merged silhouettes: cut at the concave junctions (`order` is free here)
                n_cut = _split_marks(
                    members, nm, rng, px, py, flag, dphi, fp[_SPLIT_WINDOW], fp[_SPLIT_REACH], fp[_SPLIT_PROM],
                    fp[_SPLIT_MIN_PIECE], max_w, fp[_SPLIT_PART], fp[_SPLIT_ROUND], split_fmax, order,
                )
            lo = 0
            for q in range(n_cut + 1):
                hi = order[q] if q < n_cut else nm
                ncl = _piece(
                    members, lo, hi, px, py, flag, min_pts, max_pts, min_w, max_w, s_minw, s_rel, s_abs,
                    rad_min, rad_max, rho, fit_iters, f_x, f_y, f_r, f_fr, f_fl, ncl,
                )
                lo = hi
        # Nearest first, stable among equal ranges (scan order): an insertion sort, as there are a few
        # kept clusters per scan and np.argsort would allocate.
        for t in range(ncl):
            i = t
            key = f_r[t]
            while i > 0 and f_r[order[i - 1]] > key:
                order[i] = order[i - 1]
                i -= 1
            order[i] = t
        nk = min(ncl, kmax)
        for t in range(nk):
            i = order[t]
            c_x[t] = f_x[i]
            c_y[t] = f_y[i]
            c_rng[t] = f_fr[i]
            c_frac[t] = f_fl[i]
            c_valid[t] = True
        return nk

    @njit(cache=True)
    def _greedy_pairs(pc, pk, n, nk, rowu, used, assign, live, restart):  # pragma: no cover
        """Greedy assignment of the ``n`` listed pairs (cost ``pc``, pair ``pk = ii * nk + k`` of live track
        ``live[ii]`` and cluster ``k``): the cheapest remaining pair first, ties to the earlier listed pair,
        skipping pairs whose track (``rowu``) or cluster (``used``) is taken, both updated here. Writes
        ``assign[live[ii]] = k``, or ``-2 - k`` with ``restart`` (a re-acquisition). Taking the pairs in stable
        cost order picks the same pairs as the repeated minimum over the whole matrix
        (:func:`dugmr.perception.association.greedy`), at the cost of sorting the few gated pairs: an
        insertion sort, as np.argsort would allocate."""
        for t in range(1, n):
            key = pc[t]
            kk = pk[t]
            i = t
            while i > 0 and pc[i - 1] > key:
                pc[i] = pc[i - 1]
                pk[i] = pk[i - 1]
                i -= 1
            pc[i] = key
            pk[i] = kk
        for t in range(n):
            ii = pk[t] // nk
            k = pk[t] - ii * nk
            if rowu[ii] or used[k]:
                continue
            rowu[ii] = True
            used[k] = True
            assign[live[ii]] = -2 - k if restart else k

    @njit(cache=True, inline="always")
    def _empty_slot(  # pragma: no cover
        b, i, x, p, alive, confirmed, moving, hits, streak, misses, age, tid, birth, static, xm, pm, mu,
    ):
        """Slot ``i`` of environment ``b`` holds no track: the empty values of TrackState.reset_ (mean 0,
        covariance I, id -1)."""
        alive[b, i] = False
        confirmed[b, i] = False
        moving[b, i] = False
        static[b, i] = False
        hits[b, i] = 0
        streak[b, i] = 0
        misses[b, i] = 0
        age[b, i] = 0
        tid[b, i] = -1
        nmod = mu.shape[2]
        for j in range(nmod):
            mu[b, i, j] = 0.0
        for r_ in range(4):
            x[b, i, r_] = 0.0
            for j in range(nmod):
                xm[b, i, j, r_] = 0.0
            for c_ in range(4):
                e = 1.0 if r_ == c_ else 0.0
                p[b, i, r_, c_] = e
                for j in range(nmod):
                    pm[b, i, j, r_, c_] = e
        birth[b, i, 0] = 0.0
        birth[b, i, 1] = 0.0

    @njit(cache=True, inline="always")
    def _merge(xmi, pmi, w, xo, po, d):  # pragma: no cover
        """kalman.merge of the model estimates ``xmi`` [K, 4], ``pmi`` [K, 4, 4] with the weights ``w`` [>= K]
        into ``xo``, ``po`` (neither an input; ``d``: [>= K, 4] scratch). The upper triangle, mirrored: the
        covariances are symmetric."""
        nmod = xmi.shape[0]
        for r_ in range(4):
            acc = 0.0
            for j in range(nmod):
                acc += w[j] * xmi[j, r_]
            xo[r_] = acc
        for j in range(nmod):
            for r_ in range(4):
                d[j, r_] = xmi[j, r_] - xo[r_]
        for r_ in range(4):
            for c_ in range(r_, 4):
                acc = 0.0
                for j in range(nmod):
                    acc += w[j] * (pmi[j, r_, c_] + d[j, r_] * d[j, c_])
                po[r_, c_] = acc
                po[c_, r_] = acc

    @njit(cache=True, inline="always")
    def _predict(x0, p0, f, q, xo, po, t):  # pragma: no cover
        """kalman.predict of one model from ``x0``, ``p0`` into ``xo``, ``po`` (``t``: 4 x 4 scratch), written
        out for the block form every model has, ``F = [[I, A], [0, C]]`` (constant velocity: ``A = dt I``,
        ``C = I``; coordinated turn: kalman.turn_transition)."""
        a00, a01, a10, a11 = f[0, 2], f[0, 3], f[1, 2], f[1, 3]
        c00, c01, c10, c11 = f[2, 2], f[2, 3], f[3, 2], f[3, 3]
        vx = x0[2]
        vy = x0[3]
        xo[0] = x0[0] + a00 * vx + a01 * vy
        xo[1] = x0[1] + a10 * vx + a11 * vy
        xo[2] = c00 * vx + c01 * vy
        xo[3] = c10 * vx + c11 * vy
        for c_ in range(4):  # t = F P
            p2 = p0[2, c_]
            p3 = p0[3, c_]
            t[0, c_] = p0[0, c_] + a00 * p2 + a01 * p3
            t[1, c_] = p0[1, c_] + a10 * p2 + a11 * p3
            t[2, c_] = c00 * p2 + c01 * p3
            t[3, c_] = c10 * p2 + c11 * p3
        for r_ in range(4):  # P' = t F^T + Q, upper triangle
            t2 = t[r_, 2]
            t3 = t[r_, 3]
            f0 = t[r_, 0] + t2 * a00 + t3 * a01
            f1 = t[r_, 1] + t2 * a10 + t3 * a11
            f2 = t2 * c00 + t3 * c01
            f3 = t2 * c10 + t3 * c11
            if r_ == 0:
                po[0, 0] = f0 + q[0, 0]
            if r_ <= 1:
                po[r_, 1] = f1 + q[r_, 1]
            if r_ <= 2:
                po[r_, 2] = f2 + q[r_, 2]
            po[r_, 3] = f3 + q[r_, 3]
        for r_ in range(4):
            for c_ in range(r_ + 1, 4):
                po[c_, r_] = po[r_, c_]

    @njit(cache=True, inline="always")
    def _imm_predict(xi, pi, xmi, pmi, mui, fmat, qmat, chain, xs, ps, cv, wv, t):  # pragma: no cover
        """kalman.imm_predict of one track: the model predictions into ``xmi`` [K, 4], ``pmi`` [K, 4, 4], the
        predicted model probabilities into ``mui`` [K], the combined prediction into ``xi``, ``pi``
        (``chain[:K]``: the transition matrix; ``xs``, ``ps``, ``cv``, ``wv``, ``t``: scratch). Mixing skips
        the pairs the chain does not connect (their weight is exactly 0)."""
        nmod = xmi.shape[0]
        for j in range(nmod):
            acc = 0.0
            for i_ in range(nmod):
                acc += chain[i_, j] * mui[i_]
            cv[j] = acc
        for j in range(nmod):
            cj = cv[j]
            x0 = xs[j]
            p0 = ps[j]
            if not cj > 0.0:  # underflowed: the model keeps its own estimate (kalman.mix)
                for r_ in range(4):
                    x0[r_] = xmi[j, r_]
                    for c_ in range(4):
                        p0[r_, c_] = pmi[j, r_, c_]
                continue
            inv = 1.0 / cj
            for r_ in range(4):
                x0[r_] = 0.0
            for i_ in range(nmod):
                w = chain[i_, j] * mui[i_] * inv
                wv[i_] = w
                if w != 0.0:
                    for r_ in range(4):
                        x0[r_] += w * xmi[i_, r_]
            for r_ in range(4):
                for c_ in range(r_, 4):
                    p0[r_, c_] = 0.0
            for i_ in range(nmod):
                w = wv[i_]
                if w != 0.0:
                    for r_ in range(4):
                        t[0, r_] = xmi[i_, r_] - x0[r_]
                    for r_ in range(4):
                        dr = t[0, r_]
                        for c_ in range(r_, 4):
                            p0[r_, c_] += w * (pmi[i_, r_, c_] + dr * t[0, c_])
            for r_ in range(4):
                for c_ in range(r_ + 1, 4):
                    p0[c_, r_] = p0[r_, c_]
        for j in range(nmod):
            _predict(xs[j], ps[j], fmat[j], qmat[j], xmi[j], pmi[j], t)
        _merge(xmi, pmi, cv, xi, pi, xs)
        for j in range(nmod):
            mui[j] = cv[j]

    @njit(cache=True, inline="always")
    def _kf_update(xj, pj, zx, zy, rv, kg, tmp):  # pragma: no cover
        """kalman.update of one model in place (the symmetrised standard form); returns the innovation's
        squared Mahalanobis distance and the determinant of its covariance (the likelihood's two parts)."""
        s00 = pj[0, 0] + rv
        s01 = pj[0, 1]
        s10 = pj[1, 0]
        s11 = pj[1, 1] + rv
        det = s00 * s11 - s01 * s10
        inv = 1.0 / det
        y0 = zx - xj[0]
        y1 = zy - xj[1]
        d2 = (s11 * y0 * y0 - (s01 + s10) * y0 * y1 + s00 * y1 * y1) * inv
        i00 = s11 * inv
        i01 = -s01 * inv
        i10 = -s10 * inv
        i11 = s00 * inv
        for r_ in range(4):
            kg[r_, 0] = pj[r_, 0] * i00 + pj[r_, 1] * i10
            kg[r_, 1] = pj[r_, 0] * i01 + pj[r_, 1] * i11
        for r_ in range(4):
            xj[r_] += kg[r_, 0] * y0 + kg[r_, 1] * y1
        for r_ in range(4):  # K H P (rows 0 and 1 of P are read before any write below)
            for c_ in range(4):
                tmp[r_, c_] = kg[r_, 0] * pj[0, c_] + kg[r_, 1] * pj[1, c_]
        for r_ in range(4):
            for c_ in range(r_, 4):
                val = pj[r_, c_] - 0.5 * (tmp[r_, c_] + tmp[c_, r_])
                pj[r_, c_] = val
                pj[c_, r_] = val
        return d2, det

    @njit(cache=True, inline="always")
    def _imm_update(xi, pi, xmi, pmi, mui, zx, zy, rv, kg, tmp, lv, d):  # pragma: no cover
        """kalman.imm_update of one track in place (``mui`` [K] holds the predicted model probabilities and
        receives the posterior ones; ``lv``, ``d``: scratch)."""
        nmod = xmi.shape[0]
        low = math.inf
        for j in range(nmod):
            d2, det = _kf_update(xmi[j], pmi[j], zx, zy, rv, kg, tmp)
            lv[j] = d2
            d[j, 0] = det
            low = min(low, d2)
        # mu_j N(y_j; 0, S_j) = mu_j exp(-d2_j / 2) / (2 pi sqrt(det S_j)), scaled by exp(min d2 / 2): one exp
        # and one sqrt per model (kalman.imm_update takes the same ratio through logarithms).
        tot = 0.0
        for j in range(nmod):
            lv[j] = mui[j] * math.exp(-0.5 * (lv[j] - low)) / math.sqrt(d[j, 0])
            tot += lv[j]
        for j in range(nmod):
            mui[j] = lv[j] / tot
        _merge(xmi, pmi, mui, xi, pi, d)

    @njit(cache=True, inline="always")
    def _set_models(xi, pi, xmi, pmi, mui, chain):  # pragma: no cover
        """Every model estimate := the track's, the model probabilities := the chain's stationary ones (its
        last row; a newborn or restarted track)."""
        nmod = xmi.shape[0]
        for j in range(nmod):
            mui[j] = chain[nmod, j]
            for r_ in range(4):
                xmi[j, r_] = xi[r_]
                for c_ in range(4):
                    pmi[j, r_, c_] = pi[r_, c_]

    @njit(cache=True)
    def scratch(m, kmax, nr):  # pragma: no cover
        """The per-thread scratch buffers of :func:`_step_env` (``m`` slots, ``kmax`` clusters, ``nr`` beams)."""
        return (
            np.empty((4, 4)), np.empty(m * kmax), np.empty(m, dtype=np.int64), np.empty(kmax, dtype=np.bool_),
            np.empty(kmax, dtype=np.bool_), np.empty(m, dtype=np.int64), np.empty((8, nr)),
            np.empty((2, nr), dtype=np.bool_), np.empty(kmax, dtype=np.bool_), np.empty((5, nr + 1), dtype=np.int64),
            np.empty(kmax), np.empty(kmax), np.empty(kmax), np.empty(m, dtype=np.bool_), np.empty((4, 2)),
            np.empty((4, 4)), np.empty(m * kmax, dtype=np.int64), np.empty(m, dtype=np.bool_),
            np.empty((_MAX_MODELS, 4)), np.empty((_MAX_MODELS, 4, 4)), np.empty(m, dtype=np.bool_),
            # stitching: the newly confirmed and the hidden tracks, the stitch of each hidden one, columns taken
            np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64),
            np.empty(m, dtype=np.bool_),
            # the IMM's predicted probabilities and likelihoods
            np.empty(_MAX_MODELS), np.empty(_MAX_MODELS),
        )

    @njit(cache=True)
    def _step_env(  # pragma: no cover
        b, sc,
        scan, cos, sin, factors, pose, active, fmat, qmat, chain, fp, ip,
        x, p, alive, confirmed, moving, hits, streak, misses, age, tid, birth, static, xm, pm, mu, next_id, tick,
        smap, c_x, c_y, c_rng, c_frac, c_valid,
        o_mean, o_cov, o_valid, o_id, o_age, o_hits, o_conf, o_odom,
    ):
        """One tracking step of environment ``b`` (``sc``: :func:`scratch`). The output arrays must hold a
        complete output already (:func:`output_blocks`: the empty one, or an earlier step's): a slot that was
        not valid there and is not valid now keeps its values (the empty slot's), every other slot of row
        ``b`` is written."""
        m = alive.shape[1]
        kmax = c_valid.shape[1]
        meas_std, meas_pm = fp[_MEAS_STD], fp[_MEAS_STD_PER_M]
        init_pos, init_vel = fp[_INIT_POS_STD], fp[_INIT_VEL_STD]
        gate, gate_d, birth_d = fp[_GATE_CHI2], fp[_GATE_MAX_DIST], fp[_BIRTH_MIN_DIST]
        mov_d, mov_v, mov_chi2 = fp[_MOVING_DIST], fp[_MOVING_SPEED], fp[_MOVING_CHI2]
        dt, grace = fp[_DT], fp[_MOTION_GRACE]
        birth_hits, max_miss, req_motion = ip[_BIRTH_HITS], ip[_MAX_MISSES], ip[_REQUIRE_MOTION]
        map_on, unproven_miss, sfrac = ip[_MAP_ON], ip[_UNPROVEN_MAX_MISSES], fp[_MAP_FRACTION]
        report_miss = ip[_REPORT_MAX_MISSES]
        bias_var = fp[_BIAS_VAR]
        st_grow, st_max, st_dv = fp[_STITCH_GROWTH], fp[_STITCH_MAX_DIST], fp[_STITCH_MAX_DV]
        reacq_d, reacq_v, hidden_d = fp[_REACQUIRE_DIST], ip[_REACQUIRE_KEEP_VEL], fp[_HIDDEN_GATE_DIST]
        tmp, pc, assign, used, cand, live, wf, wb, cst, wi, zx, zy, rv, keep, kg, a, pk, rowu, xs, ps, newb = sc[:21]
        nl, hl, sa, colu, cv, lv = sc[21:]
        if not active[b]:
            for k in range(kmax):
                c_valid[b, k] = False
                c_x[b, k] = 0.0
                c_y[b, k] = 0.0
                c_rng[b, k] = math.inf
                c_frac[b, k] = 0.0
        else:
            cyaw = math.cos(np.float64(pose[b, 2]))
            syaw = math.sin(np.float64(pose[b, 2]))
            now = tick[b] + 1
            tick[b] = now
            nk = _cluster_one(
                scan[b], cos, sin, factors, fp, ip, c_x[b], c_y[b], c_rng[b], c_frac[b], c_valid[b], wf, wb, wi,
                pose[b], cyaw, syaw, now, smap[b],
            )
            # The kept clusters fill the first nk slots; nothing below reads a cluster slot beyond them.
            for k in range(nk):
                cst[k] = map_on != 0 and c_frac[b, k] >= sfrac
            # Cluster centres in the odometry frame (the robot-frame ones are returned for inspection).
            for k in range(nk):
                zx[k] = pose[b, 0] + cyaw * c_x[b, k] - syaw * c_y[b, k]
                zy[k] = pose[b, 1] + syaw * c_x[b, k] + cyaw * c_y[b, k]
                rr = c_rng[b, k] if math.isfinite(c_rng[b, k]) else 0.0
                sd = meas_std + meas_pm * rr
                rv[k] = sd * sd
            # Predict the live tracks (empty slots stay at mean 0, covariance I, as in the reference).
            na = 0
            for i in range(m):
                if not alive[b, i]:
                    continue
                live[na] = i
                na += 1
                age[b, i] += 1
                _imm_predict(
                    x[b, i], p[b, i], xm[b, i], pm[b, i], mu[b, i], fmat, qmat, chain, xs, ps, cv, lv, tmp
                )
            # Gate (live tracks x kept clusters; the kept clusters fill the first nk slots): the gated pairs,
            # listed in (slot, cluster) order.
            npair = 0
            for ii in range(na):
                i = live[ii]
                gd = hidden_d if misses[b, i] > report_miss else gate_d
                for k in range(nk):
                    y0 = zx[k] - x[b, i, 0]
                    y1 = zy[k] - x[b, i, 1]
                    if not y0 * y0 + y1 * y1 <= gd * gd:  # the cheap test first, squared (step_torch)
                        continue
                    s00 = p[b, i, 0, 0] + rv[k]
                    s01 = p[b, i, 0, 1]
                    s10 = p[b, i, 1, 0]
                    s11 = p[b, i, 1, 1] + rv[k]
                    det = s00 * s11 - s01 * s10
                    d2 = (s11 * y0 * y0 - (s01 + s10) * y0 * y1 + s00 * y1 * y1) / det
                    if d2 <= gate:
                        pc[npair] = d2 + math.log(det)  # the pair's negative log-likelihood (step_torch)
                        pk[npair] = ii * nk + k
                        npair += 1
            # Greedy: cheapest remaining pair first, ties to the lowest (slot, cluster) pair.
            for i in range(m):
                assign[i] = -1
            for ii in range(na):
                rowu[ii] = False
            for k in range(nk):
                used[k] = False
            _greedy_pairs(pc, pk, npair, nk, rowu, used, assign, live, False)
            # Re-acquisition (step_torch): confirmed, moving, unassigned tracks take the nearest unassigned
            # cluster within reacq_d of their prediction, greedily (as above); coded in assign as -2 - cluster.
            npair = 0
            for ii in range(na):
                i = live[ii]
                if assign[i] >= 0 or not confirmed[b, i] or not moving[b, i]:
                    continue
                for k in range(nk):
                    if not used[k] and not cst[k]:
                        y0 = zx[k] - x[b, i, 0]
                        y1 = zy[k] - x[b, i, 1]
                        dd = math.sqrt(y0 * y0 + y1 * y1)
                        if dd <= reacq_d:
                            pc[npair] = dd
                            pk[npair] = ii * nk + k
                            npair += 1
            _greedy_pairs(pc, pk, npair, nk, rowu, used, assign, live, True)
            # Update and life cycle.
            for k in range(nk):
                used[k] = False
            for i in range(m):
                keep[i] = False
                newb[i] = False
            # Only the live slots: an empty slot is never assigned and keeps its empty values.
            for ii in range(na):
                i = live[ii]
                k = assign[i]
                restart = k <= -2
                if restart:
                    k = -2 - k
                matched = k >= 0
                if restart:
                    used[k] = True
                    var0 = rv[k] + init_pos * init_pos
                    x[b, i, 0] = zx[k]
                    x[b, i, 1] = zy[k]
                    if reacq_v == 0:
                        x[b, i, 2] = 0.0
                        x[b, i, 3] = 0.0
                    for r_ in range(4):
                        for c_ in range(4):
                            p[b, i, r_, c_] = 0.0
                    p[b, i, 0, 0] = var0
                    p[b, i, 1, 1] = var0
                    p[b, i, 2, 2] = init_vel * init_vel
                    p[b, i, 3, 3] = init_vel * init_vel
                    _set_models(x[b, i], p[b, i], xm[b, i], pm[b, i], mu[b, i], chain)
                elif matched:
                    used[k] = True
                    _imm_update(
                        x[b, i], p[b, i], xm[b, i], pm[b, i], mu[b, i], zx[k], zy[k], rv[k], kg, tmp, lv, xs
                    )
                was_alive = alive[b, i]
                hits[b, i] += 1 if matched else 0
                if matched:
                    streak[b, i] += 1
                    misses[b, i] = 0
                else:
                    streak[b, i] = 0
                    misses[b, i] += 1 if was_alive else 0
                conf = confirmed[b, i] or (matched and streak[b, i] >= birth_hits)
                newb[i] = matched and conf and not confirmed[b, i]  # confirmed in this step (stitching below)
                confirmed[b, i] = conf
                keep[i] = was_alive and (matched or (conf and misses[b, i] < max_miss))
                if matched:
                    static[b, i] = cst[k]
                if matched and conf and not moving[b, i] and not cst[k]:
                    dx = x[b, i, 0] - birth[b, i, 0]
                    dy = x[b, i, 1] - birth[b, i, 1]
                    vx = x[b, i, 2]
                    vy = x[b, i, 3]
                    pv = p[b, i]
                    det = pv[2, 2] * pv[3, 3] - pv[2, 3] * pv[3, 2]
                    sig = (pv[3, 3] * vx * vx - (pv[2, 3] + pv[3, 2]) * vx * vy + pv[2, 2] * vy * vy) / det
                    if math.sqrt(dx * dx + dy * dy) >= mov_d or (
                        math.sqrt(vx * vx + vy * vy) >= mov_v and sig >= mov_chi2
                    ):
                        moving[b, i] = True
            # Stitching (step_torch): a track confirmed in this step takes the id of the nearest hidden track
            # within the reach grown with its hidden time and of a similar velocity; that one is deleted.
            if st_grow > 0.0:
                nn = 0
                nh = 0
                for ii in range(na):
                    i = live[ii]
                    if newb[i]:
                        nl[nn] = i
                        nn += 1
                    elif keep[i] and confirmed[b, i] and misses[b, i] > report_miss:
                        hl[nh] = i
                        nh += 1
                npair = 0
                if nn > 0:
                    for h in range(nh):
                        j = hl[h]
                        reach = min(hidden_d + st_grow * misses[b, j] * dt, st_max)
                        for a_ in range(nn):
                            i = nl[a_]
                            ex = x[b, j, 0] - x[b, i, 0]
                            ey = x[b, j, 1] - x[b, i, 1]
                            dd = math.sqrt(ex * ex + ey * ey)
                            ex = x[b, j, 2] - x[b, i, 2]
                            ey = x[b, j, 3] - x[b, i, 3]
                            if dd <= reach and math.sqrt(ex * ex + ey * ey) <= st_dv:
                                pc[npair] = dd
                                pk[npair] = h * nn + a_
                                npair += 1
                if npair > 0:
                    for h in range(nh):
                        rowu[h] = False
                        sa[hl[h]] = -1
                    for a_ in range(nn):
                        colu[a_] = False
                    _greedy_pairs(pc, pk, npair, nn, rowu, colu, sa, hl, False)
                    for h in range(nh):
                        j = hl[h]
                        if sa[j] >= 0:
                            i = nl[sa[j]]
                            tid[b, i] = tid[b, j]
                            moving[b, i] = moving[b, i] or moving[b, j]
                            keep[j] = False
            # Births into free slots, in cluster order: unassigned clusters far from every kept track
            # and from every nearer candidate (a split object gives one track).
            for k in range(nk):
                cand[k] = not used[k]
                if cand[k]:
                    for ii in range(na):  # only slots alive before the births can be kept here
                        i = live[ii]
                        ex = zx[k] - x[b, i, 0]
                        ey = zy[k] - x[b, i, 1]
                        if keep[i] and ex * ex + ey * ey < birth_d * birth_d:
                            cand[k] = False
                            break
            slot = 0
            for i in range(m):
                newb[i] = False
            for k in range(nk):
                if not cand[k]:
                    continue
                dup = False
                for j in range(k):
                    ex = zx[k] - zx[j]
                    ey = zy[k] - zy[j]
                    if cand[j] and ex * ex + ey * ey < birth_d * birth_d:
                        dup = True
                        break
                if dup:
                    continue
                while slot < m and keep[slot]:
                    slot += 1
                if slot < m:
                    i = slot
                    slot += 1
                else:  # no free slot: the longest hidden track's (step_torch), ties to the lowest slot
                    i = -1
                    for j in range(m):
                        if (
                            keep[j] and not newb[j] and confirmed[b, j] and misses[b, j] > report_miss
                            and (i < 0 or misses[b, j] > misses[b, i])
                        ):
                            i = j
                    if i < 0:
                        break
                newb[i] = True
                var0 = rv[k] + init_pos * init_pos
                x[b, i, 0] = zx[k]
                x[b, i, 1] = zy[k]
                x[b, i, 2] = 0.0
                x[b, i, 3] = 0.0
                for r_ in range(4):
                    for c_ in range(4):
                        p[b, i, r_, c_] = 0.0
                p[b, i, 0, 0] = var0
                p[b, i, 1, 1] = var0
                p[b, i, 2, 2] = init_vel * init_vel
                p[b, i, 3, 3] = init_vel * init_vel
                keep[i] = True
                alive[b, i] = True  # marks the newborn for the pass below
                confirmed[b, i] = birth_hits <= 1
                moving[b, i] = False
                hits[b, i] = 1
                streak[b, i] = 1
                misses[b, i] = 0
                age[b, i] = 0
                tid[b, i] = next_id[b]
                next_id[b] += 1
                birth[b, i, 0] = zx[k]
                birth[b, i, 1] = zy[k]
                static[b, i] = cst[k]
                _set_models(x[b, i], p[b, i], xm[b, i], pm[b, i], mu[b, i], chain)
            # Clear deleted slots.
            for i in range(m):
                if keep[i]:
                    alive[b, i] = True
                    continue
                if not alive[b, i]:  # empty already (nothing above writes to a slot that was not alive)
                    continue
                _empty_slot(
                    b, i, x, p, alive, confirmed, moving, hits, streak, misses, age, tid, birth, static, xm, pm, mu,
                )
        # Outputs in the robot frame of this scan (every environment, stepped or not).
        cyaw = math.cos(np.float64(pose[b, 2]))
        syaw = math.sin(np.float64(pose[b, 2]))
        for i in range(m):
            young = age[b, i] * dt < grace and not static[b, i] and misses[b, i] <= unproven_miss
            ok = (
                alive[b, i] and confirmed[b, i] and misses[b, i] <= report_miss
                and (moving[b, i] or req_motion == 0 or young)
            )
            was = o_valid[b, i]  # the block's content before this step (output_blocks: a complete output)
            o_valid[b, i] = ok
            o_conf[b, i] = alive[b, i] and confirmed[b, i]
            if not ok:  # mean 0, covariance I, id -1 (the reference's empty slot)
                if not was:  # already the empty slot's values: nothing to write
                    continue
                for r_ in range(4):
                    o_mean[b, i, r_] = 0.0
                    o_odom[b, i, r_] = 0.0
                    for c_ in range(4):
                        o_cov[b, i, r_, c_] = 1.0 if r_ == c_ else 0.0
                o_id[b, i] = -1
                o_age[b, i] = 0.0
                o_hits[b, i] = 0
                continue
            dx = x[b, i, 0] - pose[b, 0]
            dy = x[b, i, 1] - pose[b, 1]
            vx = x[b, i, 2]
            vy = x[b, i, 3]
            o_mean[b, i, 0] = cyaw * dx + syaw * dy
            o_mean[b, i, 1] = -syaw * dx + cyaw * dy
            o_mean[b, i, 2] = cyaw * vx + syaw * vy
            o_mean[b, i, 3] = -syaw * vx + cyaw * vy
            for r_ in range(4):
                o_odom[b, i, r_] = x[b, i, r_]
            # The centre's persistent offset along the bearing, on the position block (tracking.bias_covariance).
            mx = cyaw * dx + syaw * dy
            my = -syaw * dx + cyaw * dy
            rr = math.sqrt(mx * mx + my * my)
            ux = mx / rr if rr > 1e-9 else 1.0
            uy = my / rr if rr > 1e-9 else 0.0
            # T P T^T with T = blockdiag(R(-yaw), R(-yaw)): each 2x2 block B becomes R B R^T.
            for r0 in range(0, 4, 2):
                for c0 in range(0, 4, 2):
                    bv = bias_var if r0 + c0 == 0 else 0.0
                    b00 = p[b, i, r0, c0]
                    b01 = p[b, i, r0, c0 + 1]
                    b10 = p[b, i, r0 + 1, c0]
                    b11 = p[b, i, r0 + 1, c0 + 1]
                    t00 = cyaw * b00 + syaw * b10  # R B
                    t01 = cyaw * b01 + syaw * b11
                    t10 = -syaw * b00 + cyaw * b10
                    t11 = -syaw * b01 + cyaw * b11
                    o_cov[b, i, r0, c0] = t00 * cyaw + t01 * syaw + bv * ux * ux  # (R B) R^T
                    o_cov[b, i, r0, c0 + 1] = -t00 * syaw + t01 * cyaw + bv * ux * uy
                    o_cov[b, i, r0 + 1, c0] = t10 * cyaw + t11 * syaw + bv * ux * uy
                    o_cov[b, i, r0 + 1, c0 + 1] = -t10 * syaw + t11 * cyaw + bv * uy * uy
            o_id[b, i] = tid[b, i]
            o_age[b, i] = age[b, i] * dt
            o_hits[b, i] = hits[b, i]

    @njit(cache=True)
    def _step_kernel(  # pragma: no cover
        first, stride,
        scan, cos, sin, factors, pose, active, fmat, qmat, chain, fp, ip,
        x, p, alive, confirmed, moving, hits, streak, misses, age, tid, birth, static, xm, pm, mu, next_id, tick,
        smap, c_x, c_y, c_rng, c_frac, c_valid,
        o_mean, o_cov, o_valid, o_id, o_age, o_hits, o_conf, o_odom,
    ):
        """Environments ``first, first + stride, ...`` (a parallel caller can split the batch); scratch
        buffers are allocated once per call."""
        sc = scratch(alive.shape[1], c_valid.shape[1], scan.shape[1])
        for b in range(first, alive.shape[0], stride):
            _step_env(
                b, sc,
                scan, cos, sin, factors, pose, active, fmat, qmat, chain, fp, ip,
                x, p, alive, confirmed, moving, hits, streak, misses, age, tid, birth, static, xm, pm, mu,
                next_id, tick,
                smap, c_x, c_y, c_rng, c_frac, c_valid,
                o_mean, o_cov, o_valid, o_id, o_age, o_hits, o_conf, o_odom,
            )

    @njit(parallel=True, cache=True)
    def _step_parallel(  # pragma: no cover
        n_chunks,
        scan, cos, sin, factors, pose, active, fmat, qmat, chain, fp, ip,
        x, p, alive, confirmed, moving, hits, streak, misses, age, tid, birth, static, xm, pm, mu, next_id, tick,
        smap, c_x, c_y, c_rng, c_frac, c_valid,
        o_mean, o_cov, o_valid, o_id, o_age, o_hits, o_conf, o_odom,
    ):
        """``_step_kernel`` over ``n_chunks`` interleaved slices of the batch, one per thread (environments
        are independent; each chunk has its own scratch buffers)."""
        for t in prange(n_chunks):
            _step_kernel(
                t, n_chunks,
                scan, cos, sin, factors, pose, active, fmat, qmat, chain, fp, ip,
                x, p, alive, confirmed, moving, hits, streak, misses, age, tid, birth, static, xm, pm, mu,
                next_id, tick,
                smap, c_x, c_y, c_rng, c_frac, c_valid,
                o_mean, o_cov, o_valid, o_id, o_age, o_hits, o_conf, o_odom,
            )


if AVAILABLE:

    @njit(cache=True)
    def _reset_kernel(  # pragma: no cover
        mask, x, p, alive, confirmed, moving, hits, streak, misses, age, tid, birth, static, xm, pm, mu, next_id,
        tick, smap,
    ):
        """TrackState.reset_ for the environments where ``mask`` is True (the same fill values)."""
        for b in range(mask.shape[0]):
            if not mask[b]:
                continue
            for i in range(alive.shape[1]):
                _empty_slot(
                    b, i, x, p, alive, confirmed, moving, hits, streak, misses, age, tid, birth, static, xm, pm, mu,
                )
            next_id[b] = 0
            tick[b] = 0
            for c in range(smap.shape[1]):
                smap[b, c, 0] = 0
                smap[b, c, 1] = _NEVER
                smap[b, c, 2] = _NEVER


def reset(arrays: tuple[np.ndarray, ...], mask: torch.Tensor | None) -> None:
    """Reset the environments where ``mask`` [B] is True (all when None) through the state views."""
    b = arrays[6].shape[0]
    m = np.ones(b, dtype=np.bool_) if mask is None else mask.detach().reshape(-1).to(torch.bool).numpy()
    _reset_kernel(m, *arrays[6:])


def _np(t: torch.Tensor) -> np.ndarray:
    """A numpy view of a contiguous CPU tensor (the kernel writes through it)."""
    if not t.is_contiguous():
        raise ValueError("tracker state tensors must be contiguous")
    return t.detach().numpy()


_STATE_ORDER = (
    "x", "p", "alive", "confirmed", "moving", "hits", "streak", "misses", "age", "tid", "birth", "static", "xm",
    "pm", "mu", "next_id", "tick", "smap",
)


def views(state: TrackState, model: Model) -> tuple[np.ndarray, ...]:
    """Numpy views of the model constants and the state, in the kernel's argument order.

    Build once per state object and reuse (the state is updated in place, so the views stay valid): making
    them costs more than the kernel at small batch sizes.
    """
    consts = (_np(model.cos), _np(model.sin), _np(model.factors), _np(model.f), _np(model.q), _np(model.chain))
    return consts + tuple(_np(getattr(state, k)) for k in _STATE_ORDER)


def step(
    state: TrackState,
    scan: torch.Tensor,
    odom: torch.Tensor,
    arrays: tuple[np.ndarray, ...],
    fp: np.ndarray,
    ip: np.ndarray,
    active: torch.Tensor | None = None,
    pool: OutputPool | None = None,
) -> tuple[dict[str, torch.Tensor], tuple[np.ndarray, np.ndarray]]:
    """Advance ``state`` (a :class:`~dugmr.perception.tracking.TrackState`) in place by one scan.

    Args:
        state: the tracker state (its tensors are updated through ``arrays``).
        scan: ranges [B, R].
        odom: poses [B, >=3] (x, y, yaw first).
        arrays: ``views(state, model)``.
        fp: float parameters (``params``).
        ip: int parameters.
        active: [B] bool, environments to step (all when None).
        pool: where the output blocks come from (fresh ones when None).

    Returns:
        The robot-frame outputs (``Tracker`` key schema) and the kept clusters (robot frame, raw arrays:
        see :func:`clusters_dict`).
    """
    b, m = state.alive.shape
    kmax = int(ip[_MAX_CLUSTERS])
    # float32 inputs go in as they are (the kernel widens each value to float64, exactly as .double()).
    scan_np = _input(scan)
    pose = _input(odom)
    act = _ONES(b) if active is None else active.detach().contiguous().numpy()
    cos, sin, factors, fmat, qmat, chain = arrays[:6]
    c_xyr = np.empty((4, b, kmax))
    c_valid = np.empty((b, kmax), dtype=np.bool_)
    out = output_views(*(output_blocks(b, m) if pool is None else pool.acquire(b, m)), b, m)
    args = (
        scan_np, cos, sin, factors, pose, act, fmat, qmat, chain, fp, ip, *arrays[6:],
        c_xyr[0], c_xyr[1], c_xyr[2], c_xyr[3], c_valid, *out.values(),
    )
    run_chunked(_step_kernel, _step_parallel, b, *args)
    return {k: torch.from_numpy(a) for k, a in out.items()}, (c_xyr, c_valid)


def output_blocks(b: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fresh float32, int64 and bool blocks for the outputs of ``b`` x ``m`` slots, holding the empty output
    (every slot invalid: mean 0, covariance I, id -1, age 0, hits 0; copied from a template made once per
    shape), as the kernel expects them (:func:`_step_env`). One allocation per dtype is cheaper than eight
    at small batch sizes."""
    key = (b, m)
    if key not in _TEMPLATES:
        n = b * m
        f, i, v = np.zeros(n * _F_SLOT, dtype=np.float32), np.empty(n * 2, dtype=np.int64), np.zeros(n * 2, np.bool_)
        out = output_views(f, i, v, b, m)
        out["cov"][:] = np.eye(4, dtype=np.float32)
        out["id"][:] = -1
        out["hits"][:] = 0
        _TEMPLATES[key] = (f, i, v)
    return tuple(t.copy() for t in _TEMPLATES[key])  # type: ignore[return-value]


_TEMPLATES: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


class OutputPool:
    """Output blocks (:func:`output_blocks`) reused across steps once nothing refers to them any more.

    The kernel writes a slot of a reused block only where the slot is valid now or was valid in the block's
    last output (:func:`_step_env`); the rest already holds the empty slot's values, so a step writes the
    few tracks instead of all B x M slots. A block is reused only when no array, view or tensor made from it
    is alive: every numpy view holds a reference to its block, and the tensors ``torch.from_numpy`` made
    from those views hold the views (CPython's reference counts are exact). While the caller keeps earlier
    outputs (a rollout that stacks them at the end, a replay buffer holding them), fresh blocks are taken,
    as before; at most ``size`` blocks are kept.
    """

    def __init__(self, size: int = 4):
        self.size = size
        self.blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.reused = 0  # steps that got a reused block (tests, diagnostics)

    def acquire(self, b: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A block for ``b`` x ``m`` slots holding a complete output that nothing else refers to."""
        for blk in self.blocks:
            # Referred to by the pool's tuple, this loop's variable and getrefcount's argument only.
            if blk[0].shape[0] == b * m * _F_SLOT and all(sys.getrefcount(a) <= 3 for a in blk):
                self.reused += 1
                return blk
        blk = output_blocks(b, m)
        if len(self.blocks) >= self.size:
            self.blocks.pop(0)
        self.blocks.append(blk)
        return blk


def output_views(f: np.ndarray, i: np.ndarray, v: np.ndarray, b: int, m: int) -> dict[str, np.ndarray]:
    """The eight outputs (``Tracker`` key schema, in the kernel's argument order) as views of the blocks of
    :func:`output_blocks` (the overlapped tracker's ``_drain`` builds the same views from their addresses)."""
    n = b * m
    return {
        "mean": f[_F_MEAN * n : _F_COV * n].reshape(b, m, 4),
        "cov": f[_F_COV * n : _F_AGE * n].reshape(b, m, 4, 4),
        "valid": v[:n].reshape(b, m),
        "id": i[:n].reshape(b, m),
        "age": f[_F_AGE * n : _F_ODOM * n].reshape(b, m),
        "hits": i[n:].reshape(b, m),
        "confirmed": v[n:].reshape(b, m),
        "mean_odom": f[_F_ODOM * n :].reshape(b, m, 4),
    }


def clusters_dict(raw: tuple[np.ndarray, np.ndarray]) -> dict[str, torch.Tensor]:
    """The kept clusters returned by :func:`step` as tensors: centre [B, K, 2], range, static_frac, valid [B, K]."""
    c_xyr, c_valid = raw
    c = torch.from_numpy(c_xyr)
    # Copies: the arrays may be buffers that the next step overwrites (dugmr.perception.overlap).
    return {
        "centre": torch.stack([c[0], c[1]], dim=-1), "range": c[2].clone(), "static_frac": c[3].clone(),
        "valid": torch.from_numpy(c_valid.copy()),
    }


def _input(t: torch.Tensor) -> np.ndarray:
    t = t.detach()
    if t.dtype not in (torch.float32, torch.float64):
        t = t.to(torch.float64)
    return t.contiguous().numpy()


_ONES_CACHE: dict[int, np.ndarray] = {}


def _ONES(b: int) -> np.ndarray:  # noqa: N802 - a cached constant
    if b not in _ONES_CACHE:
        _ONES_CACHE[b] = np.ones(b, dtype=np.bool_)
    return _ONES_CACHE[b]
