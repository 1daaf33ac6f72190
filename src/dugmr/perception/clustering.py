"""Segmentation of a batch of 2-D LiDAR scans into clusters, and the filters that keep pedestrian-like ones.

Pure torch, batched over environments, float64 throughout (the thresholds compare distances of a few
centimetres; the cost is negligible). :mod:`dugmr.perception.kernels` computes the same clusters with numba
on CPU; this module is its definition and test reference.

Conventions (B scans, R beams, K kept clusters):
  scan      [B, R]  ranges in m; beam i at angle ``2 pi i / R`` counter-clockwise from the robot heading;
                    ``inf``, ``NaN``, non-positive and beyond-``range_max`` returns are invalid.
  points    robot frame (x forward, y left), the sensor at the origin.

Algorithm:
  1. Each valid beam j is linked to its predecessor, the previous valid beam p(j) going round the scan, when
     at most ``max_gap_beams`` invalid beams lie between them and their points are closer than the adaptive
     breakpoint threshold of :class:`~dugmr.perception.config.ClusterConfig`. An unlinked valid beam starts
     a cluster. Invalid beams belong to no cluster, so they never form or join one.
  2. The scan is read from the first cluster start (so a cluster across beam 0 stays whole) and clusters
     are labelled by a cumulative sum of starts; per-cluster sums come from ``scatter``.
  2b. Wide clusters (a group's merged silhouettes) are cut at their concave junctions (:func:`split_marks`):
     each cut starts a new cluster, and the labels are recomputed.
  3. Filters: number of points, chord width (first to last point) and, for clusters wide enough to tell,
     curvature (largest distance of a point from the chord): walls and box faces are straight, pedestrians
     are arcs.
  4. Centre: a first guess (the centroid pushed back along its bearing, since the visible arc lies in front
     of the body's centre), then a fixed-radius circle fit (:func:`fit_circles`).
  5. Up to ``max_clusters`` kept clusters per scan, nearest first (by the first guess).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from dugmr.perception.config import ClusterConfig

_TINY = 1e-9


def _norm(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``sqrt(x^2 + y^2)`` written out (not ``hypot``) so that the numba kernel computes the same bits."""
    return torch.sqrt(x * x + y * y)


@dataclass
class Clusters:
    """Kept clusters of a batch of scans, padded to K slots, nearest first. Robot frame, float64."""

    centre: torch.Tensor  # [B, K, 2] estimated body centre (m)
    range: torch.Tensor  # [B, K] distance of the centre from the sensor (m); inf in empty slots
    width: torch.Tensor  # [B, K] chord from the first to the last point (m)
    count: torch.Tensor  # [B, K] int64, returns in the cluster
    bend: torch.Tensor  # [B, K] largest distance of a return from the chord (m)
    flag_frac: torch.Tensor  # [B, K] fraction of the cluster's returns with ``flags`` set (0 without flags)
    valid: torch.Tensor  # [B, K] bool, the slot holds a kept cluster
    labels: torch.Tensor  # [B, R] int64, cluster label of each beam before filtering (-1 = invalid beam)
    kept_labels: torch.Tensor  # [B, K] int64, label of each kept cluster (-1 in empty slots)


def beam_tables(num_beams: int, device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """``cos`` and ``sin`` [R] of the beam angles ``2 pi i / R`` (float64), shared by both backends."""
    ang = torch.arange(num_beams, dtype=torch.float64, device=device) * (2 * math.pi / num_beams)
    return torch.cos(ang), torch.sin(ang)


def valid_beams(scan: torch.Tensor, range_max: float) -> torch.Tensor:
    """[B, R] bool: finite, positive returns within ``range_max`` (NaN and inf are invalid)."""
    return torch.isfinite(scan) & (scan > 0) & (scan <= range_max)


def break_factors(num_beams: int, cfg: ClusterConfig) -> torch.Tensor:
    """``sin(g dphi) / sin(lambda - g dphi)`` [max_gap_beams + 2] for beams ``g`` apart (index 0 unused).

    A table rather than a ``sin`` per beam: both backends read the same numbers, and the numba kernel
    avoids two transcendentals per return.
    """
    dphi = 2 * math.pi / num_beams
    lam = math.radians(cfg.lambda_deg)
    # sin(lam - g dphi) > 0 for every allowed gap (validated: lam > (max_gap + 1) dphi).
    vals = [0.0] + [math.sin(g * dphi) / math.sin(lam - g * dphi) for g in range(1, cfg.max_gap_beams + 2)]
    return torch.tensor(vals, dtype=torch.float64)


def break_threshold(r: torch.Tensor, gap: torch.Tensor, factors: torch.Tensor, cfg: ClusterConfig) -> torch.Tensor:
    """Adaptive breakpoint distance ``max(r F[gap] + 3 sigma_r, min_break)`` (Borges and Aldon 2004)."""
    return (r * factors.to(r.device)[gap] + 3 * cfg.sigma_r).clamp_min(cfg.min_break)


def cluster_scan(
    scan: torch.Tensor,  # [B, R]
    cfg: ClusterConfig,
    range_max: float,
    max_clusters: int,
    tables: tuple[torch.Tensor, torch.Tensor] | None = None,
    flags: torch.Tensor | None = None,
    split_flag_max: float = 1.0,
) -> Clusters:
    """Cluster a batch of scans and keep the pedestrian-like clusters (see the module docstring).

    Args:
        scan: ranges [B, R] (any float dtype; NaN and inf are invalid beams).
        cfg: clustering thresholds and filters.
        range_max: returns beyond this are invalid.
        max_clusters: K, kept clusters per scan (nearest first when there are more).
        tables: ``beam_tables(R)`` to reuse.
        flags: optional [B, R] bool per beam (e.g. "in a persistent static-map cell"); each kept cluster
            reports the fraction of its returns flagged.
        split_flag_max: a wide piece with more than this fraction of its returns flagged is not cut into
            body-wide parts (static_map.fraction in the tracker: furniture is not a row of people).

    Returns:
        The kept clusters, padded to K slots.
    """
    b, r = scan.shape
    dev = scan.device
    cos, sin = tables if tables is not None else beam_tables(r, dev)
    rng = scan.to(torch.float64)
    valid = valid_beams(rng, range_max)  # [B, R]
    rng = torch.where(valid, rng, torch.zeros_like(rng))
    px, py = rng * cos, rng * sin  # [B, R]

    # 1. Predecessor p(j): the last valid beam before j going round; `gap` beams apart (R when j is alone).
    pos2 = torch.arange(2 * r, device=dev)
    v2 = torch.cat([valid, valid], dim=1)  # [B, 2R]
    last = torch.cummax(torch.where(v2, pos2, torch.full_like(pos2, -1)), dim=1).values
    prev2 = last[:, r - 1 : 2 * r - 1]  # [B, R] position (in the doubled scan) of p(j) for beam j at R + j
    gap = (r + torch.arange(r, device=dev)) - prev2  # >= 1; > R when the scan has no valid beam
    pidx = torch.remainder(prev2, r)
    qx, qy, qr = px.gather(1, pidx), py.gather(1, pidx), rng.gather(1, pidx)
    dx, dy = px - qx, py - qy
    factors = break_factors(r, cfg)
    thr = break_threshold(torch.minimum(rng, qr), gap.clamp(max=cfg.max_gap_beams + 1), factors, cfg)
    linked = (gap <= cfg.max_gap_beams + 1) & (dx * dx + dy * dy <= thr * thr)  # squared: no sqrt per beam
    start = valid & ~linked  # [B, R]
    # A ring with no break (all beams linked): one cluster starting at its first valid beam.
    no_start = ~start.any(dim=1) & valid.any(dim=1)
    first_valid = valid.to(torch.int8).argmax(dim=1)
    start = start | (no_start[:, None] & (torch.arange(r, device=dev)[None] == first_valid[:, None]))

    start = _split_wide(start, valid, rng, px, py, cfg, flags, split_flag_max)

    # 2. Read each scan from its first cluster start, label by cumulative starts.
    s0 = start.to(torch.int8).argmax(dim=1)  # [B]
    order = torch.remainder(s0[:, None] + torch.arange(r, device=dev)[None], r)  # [B, R] beam at position o
    st_o = start.gather(1, order)
    va_o = valid.gather(1, order)
    lab_o = torch.cumsum(st_o.to(torch.int64), dim=1) - 1
    lab_o = torch.where(va_o, lab_o, torch.full_like(lab_o, r))  # invalid beams go to a dump slot
    labels = torch.full((b, r), -1, dtype=torch.int64, device=dev)
    labels.scatter_(1, order, torch.where(va_o, lab_o, torch.full_like(lab_o, -1)))

    x_o, y_o = px.gather(1, order), py.gather(1, order)
    one = torch.ones_like(x_o)
    z = torch.zeros(b, r + 1, dtype=torch.float64, device=dev)
    cnt = z.scatter_add(1, lab_o, one)
    sx = z.scatter_add(1, lab_o, x_o)
    sy = z.scatter_add(1, lab_o, y_o)
    o_idx = torch.arange(r, device=dev).expand(b, r)
    first = torch.full((b, r + 1), r, dtype=torch.int64, device=dev).scatter_reduce(
        1, lab_o, o_idx, reduce="amin", include_self=True
    )
    lastp = torch.full((b, r + 1), -1, dtype=torch.int64, device=dev).scatter_reduce(
        1, lab_o, o_idx, reduce="amax", include_self=True
    )
    first, lastp = first[:, :r].clamp(max=r - 1), lastp[:, :r].clamp(min=0)
    cnt, sx, sy = cnt[:, :r], sx[:, :r], sy[:, :r]
    ax, ay = x_o.gather(1, first), y_o.gather(1, first)  # [B, R] first point of cluster k
    ex, ey = x_o.gather(1, lastp) - ax, y_o.gather(1, lastp) - ay
    width = _norm(ex, ey)

    # 3. Curvature: largest distance of a point from its cluster's chord.
    lab_c = lab_o.clamp(max=r - 1)
    pax, pay = x_o - ax.gather(1, lab_c), y_o - ay.gather(1, lab_c)
    pex, pey, pw = ex.gather(1, lab_c), ey.gather(1, lab_c), width.gather(1, lab_c)
    dev_pt = torch.where(pw > _TINY, (pax * pey - pay * pex).abs() / pw.clamp_min(_TINY), _norm(pax, pay))
    dev_pt = torch.where(va_o, dev_pt, torch.zeros_like(dev_pt))
    bend = torch.zeros(b, r + 1, dtype=torch.float64, device=dev).scatter_reduce(
        1, lab_o, dev_pt, reduce="amax", include_self=True
    )[:, :r]

    if flags is not None:
        f_o = (flags.gather(1, order) & va_o).to(torch.float64)
        frac = z.scatter_add(1, lab_o, f_o)[:, :r] / cnt.clamp_min(1.0)
    else:
        frac = torch.zeros_like(cnt)

    keep = (
        (cnt >= cfg.min_points)
        & (cnt <= cfg.max_points)
        & (width >= cfg.min_width)
        & (width <= cfg.max_width)
        & ((width < cfg.straight_min_width) | (bend >= torch.clamp(cfg.straight_rel * width, min=cfg.straight_abs)))
    )

    # 4. First guess of the centre: behind the visible arc.
    n = cnt.clamp_min(1.0)
    cx, cy = sx / n, sy / n
    cr = _norm(cx, cy).clamp_min(_TINY)
    push = (math.pi / 4) * (width / 2).clamp(cfg.radius_min, cfg.radius_max)
    cx, cy = cx + push * cx / cr, cy + push * cy / cr
    crange = _norm(cx, cy)

    # 5. Nearest K kept clusters (by the first guess), then the circle fit on those.
    k = min(max_clusters, r)
    score = torch.where(keep, crange, torch.full_like(crange, float("inf")))
    top, idx = torch.topk(score, k, dim=1, largest=False, sorted=True)
    kept = torch.isfinite(top)
    guess = torch.stack([cx.gather(1, idx), cy.gather(1, idx)], dim=-1)  # [B, K, 2]
    slot_of = torch.full((b, r + 1), k, dtype=torch.int64, device=dev)  # label -> slot (k = none)
    slot_of.scatter_(1, torch.where(kept, idx, torch.full_like(idx, r)), torch.arange(k, device=dev).expand(b, k))
    slot_of[:, r] = k
    centre = fit_circles(x_o, y_o, slot_of.gather(1, lab_o), guess, cfg)
    centre = torch.where(kept[..., None], centre, torch.zeros_like(centre))
    out = Clusters(
        centre=centre,
        range=torch.where(kept, _norm(centre[..., 0], centre[..., 1]), top),
        width=torch.where(kept, width.gather(1, idx), torch.zeros_like(top)),
        count=torch.where(kept, cnt.gather(1, idx), torch.zeros_like(top)).to(torch.int64),
        bend=torch.where(kept, bend.gather(1, idx), torch.zeros_like(top)),
        flag_frac=torch.where(kept, frac.gather(1, idx), torch.zeros_like(top)),
        valid=kept,
        labels=labels,
        kept_labels=torch.where(kept, idx, torch.full_like(idx, -1)),
    )
    if k < max_clusters:
        out = _pad(out, max_clusters)
    return out


def split_marks(  # noqa: ANN201
    members, nm, rng, px, py, flag, dphi, win, reach, prom, min_piece, max_width, part, round_ratio, flag_max,  # noqa: ANN001
    marks,
):
    """Cuts of one wide cluster into people; returns their number, written in order to ``marks``.

    ``members[:nm]`` are the cluster's beams in scan order (indices into ``rng``, ``px``, ``py``).

    1. Concave junctions: member ``t`` is one when its range is the largest within ``win`` metres of arc on
       either side (strictly before it, at least after it, so a tie cuts once), exceeds the smallest range
       within ``reach`` metres on each side by ``prom``, and both end points are at least ``min_piece`` from
       it.
    2. A piece still wider than ``max_width`` (bodies that overlap too much for a junction to show, or a
       far group hit by a few noisy beams each) is cut into ``round(chord / part)`` (at least 2) parts of
       equal length along its chord, unless it bulges from its chord by ``round_ratio`` of the chord or
       more (one large round object) or more than ``flag_max`` of its returns have ``flag`` set (static).

    A cut before member ``t`` is recorded as ``t``, the first member of the next piece. Plain Python on
    numpy arrays: the torch reference calls it as it is, the numba kernel compiles this same function.
    """
    junc = np.empty(nm + 1, dtype=np.int64)
    nj = 0
    j0 = members[0]
    j1 = members[nm - 1]
    for t in range(1, nm - 1):
        j = members[t]
        rt = rng[j]
        h = max(1, int(win / (rt * dphi)))
        ok = True
        for u in range(max(0, t - h), min(nm, t + h + 1)):
            ru = rng[members[u]]
            if (u < t and ru >= rt) or (u > t and ru > rt):
                ok = False
                break
        if not ok:
            continue
        hr = max(2, int(reach / (rt * dphi)))
        lmin = rt
        for u in range(max(0, t - hr), t):
            lmin = min(lmin, rng[members[u]])
        rmin = rt
        for u in range(t + 1, min(nm, t + hr + 1)):
            rmin = min(rmin, rng[members[u]])
        if rt - lmin < prom or rt - rmin < prom:
            continue
        dx0 = px[j] - px[j0]
        dy0 = py[j] - py[j0]
        dx1 = px[j1] - px[j]
        dy1 = py[j1] - py[j]
        if math.sqrt(dx0 * dx0 + dy0 * dy0) < min_piece or math.sqrt(dx1 * dx1 + dy1 * dy1) < min_piece:
            continue
        junc[nj] = t + 1
        nj += 1
    junc[nj] = nm
    cnt = 0
    lo = 0
    for q in range(nj + 1):
        hi = junc[q]
        ja = members[lo]
        ex = px[members[hi - 1]] - px[ja]
        ey = py[members[hi - 1]] - py[ja]
        w2 = ex * ex + ey * ey
        w = math.sqrt(w2)
        bend = 0.0
        nf = 0
        if w > max_width:
            for t in range(lo + 1, hi - 1):
                j = members[t]
                bend = max(bend, abs((px[j] - px[ja]) * ey - (py[j] - py[ja]) * ex) / w)
            for t in range(lo, hi):
                if flag[members[t]]:
                    nf += 1
        # One round object's arc bulges by up to half its chord (a semicircle); people abreast by a quarter
        # (two) or less: an arc that bulges more is furniture, a pillar, not a row of people.
        # Returns that persist in the static map are furniture or a box corner, never a row of people.
        if w > max_width and bend < round_ratio * w and nf <= flag_max * (hi - lo):
            n = max(2, int(w / part + 0.5))
            prev = 0
            for t in range(lo + 1, hi):
                j = members[t]
                f = ((px[j] - px[ja]) * ex + (py[j] - py[ja]) * ey) / w2
                k = min(n - 1, max(0, int(f * n)))
                if k > prev:
                    marks[cnt] = t
                    cnt += 1
                    prev = k
        if hi < nm:
            marks[cnt] = hi
            cnt += 1
        lo = hi
    return cnt


def _bends(
    mem: list[int], xx: np.ndarray, yy: np.ndarray, ex: float, ey: float, w: float, cfg: ClusterConfig
) -> bool:
    """The cluster ``mem`` deviates from its chord by ``straight_abs`` (the kernel's arithmetic, so both
    decide alike)."""
    bend = 0.0
    for j in mem:
        qx, qy = xx[j] - xx[mem[0]], yy[j] - yy[mem[0]]
        bend = max(bend, abs(qx * ey - qy * ex) / max(w, 1e-9))
    # Only the absolute threshold: a far group, a few noisy beams per body, bends less than a near one.
    return bend >= cfg.straight_abs


def _split_wide(
    start: torch.Tensor, valid: torch.Tensor, rng: torch.Tensor, px: torch.Tensor, py: torch.Tensor,
    cfg: ClusterConfig, flags: torch.Tensor | None, flag_max: float,
) -> torch.Tensor:
    """``start`` [B, R] with the cuts of every wide cluster (chord in (split_min_width, split_max_width],
    a point count within the filters) added. Loops in Python over the few wide clusters, on the CPU."""
    b, r = start.shape
    if b == 0 or not bool(start.any()):
        return start
    st, va = start.cpu().numpy(), valid.cpu().numpy()
    rr, xx, yy = rng.cpu().numpy(), px.cpu().numpy(), py.cpu().numpy()
    ff = (flags & valid).cpu().numpy() if flags is not None else np.zeros_like(va)
    out = st.copy()
    dphi = 2 * math.pi / r
    marks = [0] * r
    for e in range(b):
        beams = [j for j in range(r) if va[e, j]]
        if not beams:
            continue
        s_first = next(i for i, j in enumerate(beams) if st[e, j])
        ring = beams[s_first:] + beams[:s_first]  # valid beams from the first start round the ring
        cuts = [i for i, j in enumerate(ring) if st[e, j]] + [len(ring)]
        for c in range(len(cuts) - 1):
            mem = ring[cuts[c] : cuts[c + 1]]
            nm = len(mem)
            if not cfg.min_points <= nm <= cfg.max_points:
                continue
            ex, ey = xx[e, mem[-1]] - xx[e, mem[0]], yy[e, mem[-1]] - yy[e, mem[0]]
            w = math.sqrt(ex * ex + ey * ey)
            if not cfg.split_min_width < w <= cfg.split_max_width:
                continue
            if not _bends(mem, xx[e], yy[e], ex, ey, w, cfg):
                continue  # straight: a wall or a box face, nothing to cut (and the common case: skip it fast)
            n = split_marks(
                np.asarray(mem), nm, rr[e], xx[e], yy[e], ff[e], dphi, cfg.split_window, cfg.split_reach,
                cfg.split_prominence, cfg.split_min_piece, cfg.max_width, cfg.split_part_width,
                cfg.split_round_ratio, flag_max, marks,
            )
            for i in range(n):
                out[e, mem[marks[i]]] = True
    return torch.from_numpy(out).to(start.device)


def fit_circles(
    x: torch.Tensor,  # [B, R] returns
    y: torch.Tensor,
    slot: torch.Tensor,  # [B, R] int64, cluster slot of each return (K = none)
    guess: torch.Tensor,  # [B, K, 2]
    cfg: ClusterConfig,
) -> torch.Tensor:
    """Centres [B, K, 2] of circles of radius ``fit_radius`` fitted to each slot's returns.

    Gauss-Newton on ``sum_i (|p_i - c| - rho)^2`` from ``guess``: with ``u_i = (p_i - c) / |p_i - c|``,
    ``c <- c + (sum u u^T + eps I)^-1 sum u_i (|p_i - c| - rho)``. A fit ending farther than ``rho`` from
    the guess has diverged (a straight or tiny cluster) and keeps the guess.
    """
    b, k = guess.shape[:2]
    rho = cfg.fit_radius
    c = guess
    zero = torch.zeros(b, 1, 2, dtype=guess.dtype, device=guess.device)
    for _ in range(cfg.fit_iters):
        cb = torch.cat([c, zero], dim=1).gather(1, slot[..., None].expand(b, slot.shape[1], 2))  # [B, R, 2]
        dx, dy = x - cb[..., 0], y - cb[..., 1]
        nrm = _norm(dx, dy).clamp_min(_TINY)
        ux, uy = dx / nrm, dy / nrm
        res = nrm - rho
        z = torch.zeros(b, k + 1, dtype=x.dtype, device=x.device)
        hxx = z.scatter_add(1, slot, ux * ux)[:, :k] + 1e-6
        hxy = z.scatter_add(1, slot, ux * uy)[:, :k]
        hyy = z.scatter_add(1, slot, uy * uy)[:, :k] + 1e-6
        gx = z.scatter_add(1, slot, ux * res)[:, :k]
        gy = z.scatter_add(1, slot, uy * res)[:, :k]
        det = hxx * hyy - hxy * hxy
        c = c + torch.stack([(hyy * gx - hxy * gy) / det, (hxx * gy - hxy * gx) / det], dim=-1)
    moved = guess - c
    diverged = _norm(moved[..., 0], moved[..., 1]) > rho
    return torch.where(diverged[..., None] | ~torch.isfinite(c), guess, c)


def _pad(c: Clusters, k: int) -> Clusters:
    """Pad the cluster slots to ``k`` (only when the scan has fewer beams than slots)."""
    extra = k - c.valid.shape[1]

    def pad(t: torch.Tensor, value: float) -> torch.Tensor:
        shape = (t.shape[0], extra, *t.shape[2:])
        return torch.cat([t, torch.full(shape, value, dtype=t.dtype, device=t.device)], dim=1)

    return Clusters(
        centre=pad(c.centre, 0.0),
        range=pad(c.range, float("inf")),
        width=pad(c.width, 0.0),
        count=pad(c.count, 0),
        bend=pad(c.bend, 0.0),
        flag_frac=pad(c.flag_frac, 0.0),
        valid=pad(c.valid, False),
        labels=c.labels,
        kept_labels=pad(c.kept_labels, -1),
    )
