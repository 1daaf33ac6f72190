"""Multi-object tracking of LiDAR clusters, batched over environments: association, IMM filter, life cycle.

Tracks live in the odometry (world) frame, so the robot's own motion creates no apparent velocity; the
outputs are transformed into the current robot frame (:func:`robot_frame_outputs`). One step
(:func:`step_torch`, or the numba kernel in :mod:`dugmr.perception.kernels` that computes the same thing):

  1. cluster the scan (:func:`dugmr.perception.clustering.cluster_scan`) and move the cluster centres to the
     odometry frame with the scan's pose;
  2. predict every live track by ``dt`` with the IMM (:func:`dugmr.perception.kalman.imm_predict`: a quiet
     and a manoeuvre constant-velocity model, and optionally two coordinated-turn models of the fixed rates
     +-``turn_rate``; :func:`model_set`); a track with no cluster this step keeps only the
     prediction, so its covariance grows while it is occluded;
  3. gate: squared Mahalanobis distance ``y^T S^-1 y <= gate_chi2`` (the combined prediction) and
     ``|y| <= gate_max_dist`` (``hidden_gate_max_dist`` for a track coasting beyond ``report_max_misses``);
  4. assign (greedy nearest pairs, or Hungarian as the reference) and update the matched tracks
     (:func:`dugmr.perception.kalman.imm_update`);
  5. life cycle: a tentative track is confirmed after ``birth_hits`` consecutive hits and deleted at its
     first miss; a confirmed track is deleted after ``max_misses`` consecutive misses; an unassigned cluster
     farther than ``birth_min_dist`` from every live track (and from every nearer such cluster) starts a
     tentative track in a free slot (when all M slots are taken, in the slot of the longest-hidden track,
     else none); ids count up per environment from 0
     after each reset;
  6. motion latch: a confirmed track is marked moving once it has moved ``moving_dist`` from its birth
     point or its speed is significant (see :class:`~dugmr.perception.config.AssociationConfig`).

The state (:class:`TrackState`) is B x M slots, float64 for the filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch

from dugmr.perception import association, kalman
from dugmr.perception.clustering import Clusters, beam_tables, break_factors, cluster_scan
from dugmr.perception.config import TrackerConfig


@dataclass
class TrackState:
    """Per-environment tracker state. Every field has the batch as its first dimension."""

    x: torch.Tensor  # [B, M, 4] float64, mean (x, y, vx, vy), odometry frame (the IMM's combined estimate)
    p: torch.Tensor  # [B, M, 4, 4] float64, covariance
    alive: torch.Tensor  # [B, M] bool, the slot holds a track (tentative or confirmed)
    confirmed: torch.Tensor  # [B, M] bool
    moving: torch.Tensor  # [B, M] bool, latched motion flag
    hits: torch.Tensor  # [B, M] int64, clusters assigned over the track's life
    streak: torch.Tensor  # [B, M] int64, consecutive hits
    misses: torch.Tensor  # [B, M] int64, consecutive misses
    age: torch.Tensor  # [B, M] int64, steps since birth
    tid: torch.Tensor  # [B, M] int64, id, unique within an episode of one environment
    birth: torch.Tensor  # [B, M, 2] float64, position of the birth cluster
    static: torch.Tensor  # [B, M] bool, the last cluster assigned was static-looking (StaticMapConfig)
    # The IMM's K model-conditioned estimates (model_set: quiet, manoeuvre, turn +, turn -; dugmr.perception.
    # kalman) and the model probabilities. Empty slots: means 0, covariances I, mu 0.
    xm: torch.Tensor  # [B, M, K, 4] float64
    pm: torch.Tensor  # [B, M, K, 4, 4] float64
    mu: torch.Tensor  # [B, M, K] float64
    next_id: torch.Tensor  # [B] int64
    tick: torch.Tensor  # [B] int64, scans processed in this episode (the static map's clock)
    # Static map [B, G*G + 1, 3] int32, per cell the ticks of (the first return of its current run, its last
    # return, its last return while proven static); the last cell is spare (the torch path sends invalid
    # returns there). One cell's three ticks share a cache line: the map is the tracker's largest state.
    smap: torch.Tensor

    @classmethod
    def empty(
        cls, batch: int, slots: int, map_cells: int, device: torch.device | str = "cpu", models: int = 2
    ) -> TrackState:
        """A state with no tracks and an empty static map of ``map_cells`` cells, for an IMM of ``models``
        models."""
        st = cls(**{f.name: torch.empty(0) for f in fields(cls)})
        for name, (shape, dtype, _) in _layout(batch, slots, map_cells, models).items():
            setattr(st, name, torch.empty(shape, dtype=dtype, device=device))
        st.reset_()
        return st

    @property
    def batch(self) -> int:
        return self.alive.shape[0]

    @property
    def slots(self) -> int:
        return self.alive.shape[1]

    def tensors(self) -> dict[str, torch.Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def clone(self) -> TrackState:
        return TrackState(**{k: v.clone() for k, v in self.tensors().items()})

    def where(self, mask: torch.Tensor, other: TrackState) -> TrackState:
        """``self`` in environments where ``mask`` [B] is True, ``other`` elsewhere."""
        out = {}
        for k, v in self.tensors().items():
            m = mask.reshape(-1, *([1] * (v.dim() - 1)))
            out[k] = torch.where(m, v, getattr(other, k))
        return TrackState(**out)

    def reset_(self, mask: torch.Tensor | None = None) -> None:
        """Forget the tracks and the map of the environments where ``mask`` [B] is True (all when None).

        In place and only on the masked rows: a partial reset costs nothing for the other environments.
        """
        layout = _layout(self.batch, self.slots, self.smap.shape[1], self.mu.shape[2])
        rows = slice(None) if mask is None else mask.reshape(-1).nonzero().flatten()
        if not isinstance(rows, slice) and rows.numel() == 0:
            return
        for name, (_, _, fill) in layout.items():
            t = getattr(self, name)
            if name in ("p", "pm"):
                t[rows] = torch.eye(4, dtype=t.dtype, device=t.device)
            elif name == "smap":
                t[rows] = torch.tensor([0, _NEVER, _NEVER], dtype=t.dtype, device=t.device)
            else:
                t[rows] = fill


# Never-seen cells: their last return lies far enough in the past that any return restarts the history.
_NEVER = -(2**30)
# Added to cell coordinates before truncation (valid within 2^20 cells, 262 km at 0.25 m, of the origin).
CELL_OFFSET = float(2**20)


def _layout(
    b: int, m: int, cells: int, k: int = 2
) -> dict[str, tuple[tuple[int, ...], torch.dtype, float | int | bool]]:
    """Shape, dtype and empty value of every state field."""
    f64, i64, i32, bl = torch.float64, torch.int64, torch.int32, torch.bool
    return {
        "x": ((b, m, 4), f64, 0.0),
        "p": ((b, m, 4, 4), f64, 0.0),  # identity, see reset_
        "alive": ((b, m), bl, False),
        "confirmed": ((b, m), bl, False),
        "moving": ((b, m), bl, False),
        "hits": ((b, m), i64, 0),
        "streak": ((b, m), i64, 0),
        "misses": ((b, m), i64, 0),
        "age": ((b, m), i64, 0),
        "tid": ((b, m), i64, -1),
        "birth": ((b, m, 2), f64, 0.0),
        "static": ((b, m), bl, False),
        "xm": ((b, m, k, 4), f64, 0.0),
        "pm": ((b, m, k, 4, 4), f64, 0.0),  # identity, see reset_
        "mu": ((b, m, k), f64, 0.0),
        "next_id": ((b,), i64, 0),
        "tick": ((b,), i64, 0),
        "smap": ((b, cells, 3), i32, 0),  # (0, NEVER, NEVER), see reset_
    }


    def select(self, idx: torch.Tensor | slice | int) -> TrackState:
        """The state of the environments ``idx`` (a view where torch indexing gives one)."""
        if isinstance(idx, int):
            idx = slice(idx, idx + 1)
        return TrackState(**{k: v[idx] for k, v in self.tensors().items()})


@dataclass
class Model:
    """Constant tensors of one configuration (built once)."""

    f: torch.Tensor  # [K, 4, 4] the IMM models' transitions (model_set)
    q: torch.Tensor  # [K, 4, 4] their process noise
    # [K + 1, K]: the Markov transition matrix (rows 0..K-1, T[i, j] = P(j next | i now)) and, as its last
    # row, a newborn track's model probabilities (the chain's stationary distribution)
    chain: torch.Tensor
    cos: torch.Tensor  # [R]
    sin: torch.Tensor  # [R]
    factors: torch.Tensor  # [max_gap_beams + 2] breakpoint factors

    @classmethod
    def build(cls, cfg: TrackerConfig, device: torch.device | str = "cpu") -> Model:
        cos, sin = beam_tables(cfg.num_beams, device)
        f, q, tpm = model_set(cfg)
        chain = torch.cat([tpm, kalman.stationary(tpm)[None]])
        return cls(
            f=f.to(device),
            q=q.to(device),
            chain=chain.to(device),
            cos=cos,
            sin=sin,
            factors=break_factors(cfg.num_beams, cfg.clustering).to(device),
        )


def measurement_var(rng: torch.Tensor, cfg: TrackerConfig) -> torch.Tensor:
    """Isotropic measurement variance [...] of a cluster centre at distance ``rng``."""
    std = cfg.kalman.meas_std + cfg.kalman.meas_std_per_m * torch.where(
        torch.isfinite(rng), rng, torch.zeros_like(rng)
    )
    return std**2


def clusters_to_odom(c: Clusters, pose: torch.Tensor) -> torch.Tensor:
    """Cluster centres [B, K, 2] in the odometry frame, from the robot pose [B, 3] (x, y, yaw)."""
    cy, sy = torch.cos(pose[:, 2])[:, None], torch.sin(pose[:, 2])[:, None]
    zx, zy = c.centre[..., 0], c.centre[..., 1]
    return torch.stack([pose[:, None, 0] + cy * zx - sy * zy, pose[:, None, 1] + sy * zx + cy * zy], dim=-1)


def step_torch(
    state: TrackState,
    scan: torch.Tensor,  # [B, R]
    odom: torch.Tensor,  # [B, >=3]
    cfg: TrackerConfig,
    model: Model,
    active: torch.Tensor | None = None,  # [B] bool
) -> tuple[TrackState, Clusters]:
    """One tracking step in pure torch (the reference of the numba kernel). See the module docstring.

    Args:
        state: tracker state before the step (not modified).
        scan: ranges [B, R].
        odom: robot pose (x, y, yaw, ...) [B, >=3] in the odometry frame, at the time of the scan.
        cfg: configuration.
        model: constant tensors of ``cfg``.
        active: environments to step; the others keep their state (all when None).

    Returns:
        The new state and the clusters of this scan.
    """
    ac = cfg.association
    b, m = state.batch, state.slots
    dev = scan.device
    pose = odom[:, :3].to(torch.float64)
    tick, smap, persistent = update_static_map(state, scan, pose, cfg, model)
    clusters = cluster_scan(
        scan, cfg.clustering, cfg.range_max, cfg.max_clusters, (model.cos, model.sin), flags=persistent,
        split_flag_max=cfg.static_map.fraction if cfg.static_map.enabled else 1.0,
    )
    cstat = clusters.valid & (clusters.flag_frac >= cfg.static_map.fraction)  # [B, K] static-looking
    if not cfg.static_map.enabled:
        cstat = torch.zeros_like(cstat)
    z = clusters_to_odom(clusters, pose)  # [B, K, 2]
    kc = z.shape[1]
    rvar = measurement_var(clusters.range, cfg)  # [B, K]
    eye2 = torch.eye(2, dtype=torch.float64, device=dev)

    alive = state.alive
    # Every slot is predicted (empty ones too: cheaper than masking; they are cleared below) by the IMM.
    tpm, mu0 = model.chain[:-1], model.chain[-1]
    xm, pm, mu, x, p = kalman.imm_predict(state.xm, state.pm, state.mu, model.f, model.q, tpm)
    age = state.age + alive.to(torch.int64)

    # Gate and assign.
    y = z[:, None, :, :] - x[:, :, None, :2]  # [B, M, K, 2]
    s = p[:, :, None, :2, :2] + rvar[:, None, :, None, None] * eye2  # [B, M, K, 2, 2]
    d2 = kalman.mahalanobis2(y, s)
    # A hidden track (coasting beyond report_max_misses) has its own, tighter Euclidean gate.
    f64 = torch.float64
    gate_d = torch.where(
        state.misses > ac.report_max_misses,
        torch.tensor(ac.hidden_gate_max_dist, dtype=f64, device=dev),
        torch.tensor(ac.gate_max_dist, dtype=f64, device=dev),
    )
    gated = (
        alive[:, :, None]
        & clusters.valid[:, None, :]
        & (d2 <= ac.gate_chi2)
        & (y[..., 0] * y[..., 0] + y[..., 1] * y[..., 1] <= (gate_d * gate_d)[:, :, None])  # squared: no sqrt
    )
    # The cost is the negative log-likelihood of the pair, d2 + ln det S (up to a constant): by d2 alone a
    # track coasting behind an occluder, its covariance grown, is "near" every cluster in reach and takes a
    # newcomer's cluster from its tentative track (in the scripted crowd: recall 0.92 -> 0.85 with 2.5 s of
    # coasting); ln det S charges it for its uncertainty.
    det = s[..., 0, 0] * s[..., 1, 1] - s[..., 0, 1] * s[..., 1, 0]
    cost = torch.where(gated, d2 + torch.log(det), torch.full_like(d2, float("inf")))
    assign = association.hungarian(cost) if ac.method == "hungarian" else association.greedy(cost)
    matched = assign >= 0  # [B, M]

    # Re-acquisition: a confirmed, moving track outside every gate takes the nearest unassigned cluster
    # within reacquire_dist of its prediction, keeps its id and restarts its motion from rest (a person who
    # stopped or turned sharply leaves a constant-velocity gate within a scan or two). Never a static-looking
    # cluster: a track that lost its person must not settle on furniture or a wall fragment and be reported.
    used1 = torch.zeros(b, kc + 1, dtype=torch.bool, device=dev)
    used1.scatter_(1, torch.where(matched, assign, torch.full_like(assign, kc)), True)
    dist_pred = torch.linalg.vector_norm(y, dim=-1)  # [B, M, K]
    cand2 = (
        (alive & state.confirmed & state.moving & ~matched)[:, :, None]
        & (clusters.valid & ~used1[:, :kc] & ~cstat)[:, None, :]
        & (dist_pred <= ac.reacquire_dist)
    )
    assign2 = association.greedy(torch.where(cand2, dist_pred, torch.full_like(dist_pred, float("inf"))))
    restart = assign2 >= 0
    assign = torch.where(restart, assign2, assign)
    matched = matched | restart

    # Update the matched tracks.
    a_idx = assign.clamp_min(0)
    z_m = z.gather(1, a_idx[..., None].expand(b, m, 2))  # [B, M, 2]
    r_m = rvar.gather(1, a_idx)[..., None, None] * eye2  # [B, M, 2, 2]
    xm_u, pm_u, mu_u, x_u, p_u = kalman.imm_update(xm, pm, mu, z_m, r_m)
    v_pred = x[..., 2:]  # a restarted track keeps its predicted velocity, not one updated by the far cluster
    x = torch.where(matched[..., None], x_u, x)
    p = torch.where(matched[..., None, None], p_u, p)
    xm = torch.where(matched[..., None, None], xm_u, xm)
    pm = torch.where(matched[..., None, None, None], pm_u, pm)
    mu = torch.where(matched[..., None], mu_u, mu)
    v_r = v_pred if ac.reacquire_keep_velocity else torch.zeros_like(z_m)
    x_r = torch.cat([z_m, v_r], dim=-1)
    p_r = torch.zeros_like(p)
    var_r = rvar.gather(1, a_idx) + cfg.kalman.init_pos_std**2
    p_r[..., 0, 0] = p_r[..., 1, 1] = var_r
    p_r[..., 2, 2] = p_r[..., 3, 3] = cfg.kalman.init_vel_std**2
    x = torch.where(restart[..., None], x_r, x)
    p = torch.where(restart[..., None, None], p_r, p)
    mu = torch.where(restart[..., None], mu0.expand_as(mu), mu)
    xm = torch.where(restart[..., None, None], x_r[..., None, :], xm)
    pm = torch.where(restart[..., None, None, None], p_r[..., None, :, :], pm)

    # Life cycle.
    hits = state.hits + matched.to(torch.int64)
    streak = torch.where(matched, state.streak + 1, torch.zeros_like(state.streak))
    misses = torch.where(matched, torch.zeros_like(state.misses), state.misses + alive.to(torch.int64))
    confirmed = state.confirmed | (matched & (streak >= ac.birth_hits))
    keep = alive & (matched | (confirmed & (misses < ac.max_misses)))
    c_static = cstat.gather(1, a_idx) & matched  # [B, M] the assigned cluster is static-looking
    static = torch.where(matched, c_static, state.static)
    # A static-looking cluster never latches motion: furniture's centre drifts as the viewpoint changes.
    moving = state.moving | (matched & confirmed & ~c_static & _shows_motion(x, p, state.birth, cfg))

    # Stitching (AssociationConfig.stitch_growth): a track confirmed in this step takes the id of the nearest
    # hidden track within the reach grown with its hidden time and of a similar velocity; that one is deleted.
    tid = state.tid.clone()
    if ac.stitch_growth > 0.0:
        newc = matched & confirmed & ~state.confirmed  # [B, M]
        hid = keep & confirmed & (misses > ac.report_max_misses)
        reach = torch.clamp(
            ac.hidden_gate_max_dist + ac.stitch_growth * misses.to(torch.float64) * cfg.dt, max=ac.stitch_max_dist
        )
        dpos = torch.linalg.vector_norm(x[:, :, None, :2] - x[:, None, :, :2], dim=-1)  # [B, M(hidden), M(new)]
        dvel = torch.linalg.vector_norm(x[:, :, None, 2:] - x[:, None, :, 2:], dim=-1)
        ok = hid[:, :, None] & newc[:, None, :] & (dpos <= reach[:, :, None]) & (dvel <= ac.stitch_max_dv)
        sa = association.greedy(torch.where(ok, dpos, torch.full_like(dpos, float("inf"))))  # [B, M(hidden)]
        sb, sh = (sa >= 0).nonzero(as_tuple=True)
        sn = sa[sb, sh]
        tid[sb, sn] = state.tid[sb, sh]
        moving = moving.clone()
        moving[sb, sn] = moving[sb, sn] | moving[sb, sh]
        keep = keep.clone()
        keep[sb, sh] = False

    # Births: unassigned clusters far from every live track, into free slots in index order; when none is
    # left, into the slots of hidden tracks (confirmed, coasting beyond report_max_misses), the longest hidden
    # first: in a dense crowd the slots fill up, and a person in view matters more than one who may come back.
    used = torch.zeros(b, kc + 1, dtype=torch.bool, device=dev)
    used.scatter_(1, torch.where(matched, assign, torch.full_like(assign, kc)), True)
    e = z[:, None, :, :] - x[:, :, None, :2]  # [B, M, K, 2]
    near = (keep[:, :, None] & (e[..., 0] * e[..., 0] + e[..., 1] * e[..., 1] < ac.birth_min_dist**2)).any(dim=1)
    cand = clusters.valid & ~used[:, :kc] & ~near  # [B, K]
    # Two candidates closer than birth_min_dist are one object split in two: the nearer one (lower slot) wins.
    e = z[:, :, None, :] - z[:, None, :, :]  # [B, K(j), K(k), 2]
    dcc2 = e[..., 0] * e[..., 0] + e[..., 1] * e[..., 1]
    earlier = torch.ones(kc, kc, dtype=torch.bool, device=dev).triu(1)  # j < k
    dup = (cand[:, :, None] & earlier[None] & (dcc2 < ac.birth_min_dist**2)).any(dim=1)
    born = cand & ~dup
    free = ~keep
    hidden = keep & confirmed & (misses > ac.report_max_misses)
    order_key = torch.where(free, -1, torch.where(hidden, ac.max_misses - misses, 2 * ac.max_misses + 2))
    free_order = torch.argsort(order_key, dim=1, stable=True)  # free slots by index, then the longest hidden
    n_free = (free | hidden).sum(dim=1, keepdim=True)
    rank = torch.cumsum(born.to(torch.int64), dim=1) - 1
    born = born & (rank < n_free)
    slot = free_order.gather(1, rank.clamp(0, m - 1))  # [B, K]
    bi, ki = born.nonzero(as_tuple=True)
    si = slot[bi, ki]
    var0 = rvar[bi, ki] + cfg.kalman.init_pos_std**2
    x, p = x.clone(), p.clone()
    x[bi, si] = torch.cat([z[bi, ki], torch.zeros_like(z[bi, ki])], dim=-1)
    p0 = torch.zeros(bi.numel(), 4, 4, dtype=torch.float64, device=dev)
    p0[:, 0, 0] = p0[:, 1, 1] = var0
    p0[:, 2, 2] = p0[:, 3, 3] = cfg.kalman.init_vel_std**2
    p[bi, si] = p0
    xm, pm = xm.clone(), pm.clone()
    xm[bi, si] = x[bi, si][:, None, :]
    pm[bi, si] = p0[:, None]
    newborn = torch.zeros(b, m, dtype=torch.bool, device=dev)
    newborn[bi, si] = True
    first_id = state.next_id[:, None] + rank  # [B, K] ids in cluster order
    tid[bi, si] = first_id[bi, ki]
    birth = state.birth.clone()
    birth[bi, si] = z[bi, ki]
    newborn_static = torch.zeros(b, m, dtype=torch.bool, device=dev)
    newborn_static[bi, si] = cstat[bi, ki]
    next_id = state.next_id + born.sum(dim=1)

    alive_new = keep | newborn
    one = torch.ones_like(hits)
    zero = torch.zeros_like(hits)
    eye4 = torch.eye(4, dtype=torch.float64, device=dev)
    new = TrackState(
        # Empty slots hold mean 0 and covariance I, so both backends agree on the whole state.
        x=torch.where(alive_new[..., None], x, torch.zeros_like(x)),
        p=torch.where(alive_new[..., None, None], p, eye4.expand_as(p)),
        alive=alive_new,
        confirmed=torch.where(newborn, torch.full_like(confirmed, ac.birth_hits <= 1), confirmed & keep),
        moving=moving & keep & ~newborn,
        hits=torch.where(newborn, one, torch.where(keep, hits, zero)),
        streak=torch.where(newborn, one, torch.where(keep, streak, zero)),
        misses=torch.where(newborn | ~keep, zero, misses),
        age=torch.where(newborn | ~keep, zero, age),
        tid=torch.where(alive_new, tid, torch.full_like(tid, -1)),
        birth=torch.where(alive_new[..., None], birth, torch.zeros_like(birth)),
        static=torch.where(newborn, newborn_static, static & keep),
        xm=torch.where(alive_new[..., None, None], xm, torch.zeros_like(xm)),
        pm=torch.where(alive_new[..., None, None, None], pm, eye4.expand_as(pm)),
        mu=torch.where(newborn[..., None], mu0.expand_as(mu), torch.where(keep[..., None], mu, torch.zeros_like(mu))),
        next_id=next_id,
        tick=tick,
        smap=smap,
    )
    if active is not None:
        new = new.where(active, state)
    return new, clusters


def model_set(cfg: TrackerConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The IMM's models (:mod:`dugmr.perception.kalman`) as ``(F [K, 4, 4], Q [K, 4, 4], T [K, K])``.

    Models, in this order: the quiet constant-velocity model (``kalman.accel_std``); the manoeuvre one
    (``manoeuvre_accel_std``, unless 0); with ``turn_rate`` > 0 the coordinated-turn models of the rates
    +turn_rate and -turn_rate (``turn_accel_std``). The Markov chain ``T[i, j]`` = P(j next | i now): the
    quiet model leaves for the manoeuvre model with ``manoeuvre_enter`` and for each turn model with
    ``turn_enter``; the manoeuvre model returns to the quiet one with ``manoeuvre_leave``, each turn model
    with ``turn_leave``; no other switches; the diagonal keeps the rest. One model only (both off) is a
    plain constant-velocity filter.
    """
    k = cfg.kalman
    f64 = torch.float64
    cv = kalman.transition(cfg.dt)
    fs, qs, enter, leave = [cv], [kalman.process_noise(cfg.dt, k.accel_std)], [0.0], [0.0]
    if k.manoeuvre_accel_std != 0.0:
        fs.append(cv)
        qs.append(kalman.process_noise(cfg.dt, k.manoeuvre_accel_std))
        enter.append(k.manoeuvre_enter)
        leave.append(k.manoeuvre_leave)
    if k.turn_rate > 0.0:
        omega = math.radians(k.turn_rate)
        for sign in (1.0, -1.0):
            fs.append(kalman.turn_transition(cfg.dt, sign * omega))
            qs.append(kalman.process_noise(cfg.dt, k.turn_accel_std))
            enter.append(k.turn_enter)
            leave.append(k.turn_leave)
    n = len(fs)
    tpm = torch.zeros(n, n, dtype=f64)
    for j in range(1, n):
        tpm[0, j] = enter[j]
        tpm[j, 0] = leave[j]
    tpm = tpm + torch.diag(1.0 - tpm.sum(dim=1))
    return torch.stack(fs), torch.stack(qs), tpm


def update_static_map(
    state: TrackState, scan: torch.Tensor, pose: torch.Tensor, cfg: TrackerConfig, model: Model
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Add this scan's returns to the static map (:class:`~dugmr.perception.config.StaticMapConfig`).

    Returns:
        The new ``tick`` [B] and ``smap`` [B, G*G + 1, 3], and ``persistent`` [B, R]: the return of each
        beam lies in a cell flagged static (this scan included).
    """
    sm = cfg.static_map
    g = sm.size
    tick = state.tick + 1
    now = tick.to(torch.int32)[:, None]  # [B, 1]
    gap_steps, persist_steps, keep_steps = round(sm.gap / cfg.dt), round(sm.persist / cfg.dt), round(sm.keep / cfg.dt)
    rng = scan.to(torch.float64)
    valid = torch.isfinite(rng) & (rng > 0) & (rng <= cfg.range_max)
    rng = torch.where(valid, rng, torch.zeros_like(rng))
    px, py = rng * model.cos, rng * model.sin
    c, s = torch.cos(pose[:, 2])[:, None], torch.sin(pose[:, 2])[:, None]
    wx = pose[:, None, 0] + c * px - s * py
    wy = pose[:, None, 1] + s * px + c * py
    inv_res = 1.0 / sm.resolution
    # floor() as truncation after a positive offset, a multiple of g: the numba kernel's cheaper form.
    ix = (wx * inv_res + CELL_OFFSET).to(torch.int64) & (g - 1)
    iy = (wy * inv_res + CELL_OFFSET).to(torch.int64) & (g - 1)
    cell = torch.where(valid, iy * g + ix, torch.full_like(ix, g * g))  # invalid returns: the spare cell
    first, last, proven = state.smap[..., 0], state.smap[..., 1], state.smap[..., 2]
    last_c = last.gather(1, cell)
    # Every return of a cell in one scan reads the cell before the scan and writes the same values, so the
    # result does not depend on the scatter order.
    first_c = torch.where(valid & (now - last_c > gap_steps), now.expand_as(cell), first.gather(1, cell))
    run = valid & (now - first_c >= persist_steps)
    proven_c = torch.where(run, now.expand_as(cell), proven.gather(1, cell))
    first = first.scatter(1, cell, first_c)
    last = last.scatter(1, cell, torch.where(valid, now.expand_as(cell), last_c))
    proven = proven.scatter(1, cell, proven_c)
    persistent = valid & (now - proven_c <= keep_steps)
    return tick, torch.stack([first, last, proven], dim=-1), persistent


def _shows_motion(x: torch.Tensor, p: torch.Tensor, birth: torch.Tensor, cfg: TrackerConfig) -> torch.Tensor:
    """[B, M] bool: moved ``moving_dist`` from birth, or a significant speed above ``moving_speed``."""
    ac = cfg.association
    moved = torch.linalg.vector_norm(x[..., :2] - birth, dim=-1) >= ac.moving_dist
    v = x[..., 2:]
    fast = torch.linalg.vector_norm(v, dim=-1) >= ac.moving_speed
    sig = kalman.mahalanobis2(v, p[..., 2:, 2:]) >= ac.moving_chi2
    return moved | (fast & sig)


def reported(state: TrackState, cfg: TrackerConfig) -> torch.Tensor:
    """[B, M] bool: the tracks handed to the observation stage: confirmed, coasting for at most
    ``report_max_misses`` scans, and when motion is required,
    moving, or (unproven) younger than ``motion_grace``, not on a static-looking cluster and not coasting for
    more than ``unproven_max_misses`` scans."""
    ok = state.alive & state.confirmed & (state.misses <= cfg.association.report_max_misses)
    if cfg.association.require_motion:
        ac = cfg.association
        young = state.age.to(torch.float64) * cfg.dt < ac.motion_grace
        unproven_ok = young & ~state.static & (state.misses <= ac.unproven_max_misses)
        ok = ok & (state.moving | unproven_ok)
    return ok


def robot_frame_outputs(state: TrackState, odom: torch.Tensor, cfg: TrackerConfig) -> dict[str, torch.Tensor]:
    """The tracks in the robot frame of ``odom`` [B, >=3] (float32); the key schema of ``Tracker``.

    Slots that are not ``valid`` hold mean 0 and covariance I (so that an unmasked inverse never fails).
    """
    pose = odom[:, :3].to(torch.float64)
    c, s = torch.cos(pose[:, 2]), torch.sin(pose[:, 2])
    # Rotation from the odometry to the robot frame: R(-yaw).
    rot = torch.stack([torch.stack([c, s], -1), torch.stack([-s, c], -1)], -2)  # [B, 2, 2]
    t = torch.zeros(state.batch, 4, 4, dtype=torch.float64, device=odom.device)
    t[:, :2, :2] = rot
    t[:, 2:, 2:] = rot
    rel = state.x.clone()
    rel[..., :2] = rel[..., :2] - pose[:, None, :2]
    mean = (t[:, None] @ rel[..., None])[..., 0]  # [B, M, 4]
    cov = t[:, None] @ state.p @ t[:, None].transpose(-1, -2)
    # The centre's persistent offset along the bearing (KalmanConfig.centre_bias_std): sigma_b^2 u u^T.
    bias_var = cfg.kalman.centre_bias_std**2
    if bias_var > 0.0:
        cov = cov + bias_covariance(mean[..., :2], bias_var)
    valid = reported(state, cfg)
    eye = torch.eye(4, dtype=torch.float64, device=odom.device)
    return _pack(state, mean, cov, valid, eye, cfg)


def bias_covariance(pos: torch.Tensor, bias_var: float) -> torch.Tensor:
    """[..., 4, 4]: ``bias_var u u^T`` in the position block, ``u`` the unit bearing of the robot-frame
    position ``pos`` [..., 2] (the x axis at the origin)."""
    r = torch.linalg.vector_norm(pos, dim=-1)
    far = r > 1e-9
    ux = torch.where(far, pos[..., 0] / torch.where(far, r, torch.ones_like(r)), torch.ones_like(r))
    uy = torch.where(far, pos[..., 1] / torch.where(far, r, torch.ones_like(r)), torch.zeros_like(r))
    out = torch.zeros(*pos.shape[:-1], 4, 4, dtype=pos.dtype, device=pos.device)
    out[..., 0, 0] = bias_var * ux * ux
    out[..., 0, 1] = out[..., 1, 0] = bias_var * ux * uy
    out[..., 1, 1] = bias_var * uy * uy
    return out


def _pack(
    state: TrackState, mean: torch.Tensor, cov: torch.Tensor, valid: torch.Tensor, eye: torch.Tensor,
    cfg: TrackerConfig,
) -> dict[str, torch.Tensor]:
    f32 = torch.float32
    v4 = valid[..., None]
    return {
        "mean": torch.where(v4, mean, torch.zeros_like(mean)).to(f32),
        "cov": torch.where(v4[..., None], cov, eye.expand_as(cov)).to(f32),
        "valid": valid,
        "id": torch.where(valid, state.tid, torch.full_like(state.tid, -1)),
        "age": torch.where(valid, state.age.to(torch.float64) * cfg.dt, torch.zeros_like(mean[..., 0])).to(f32),
        "hits": torch.where(valid, state.hits, torch.zeros_like(state.hits)),
        "confirmed": state.alive & state.confirmed,
        "mean_odom": torch.where(v4, state.x, torch.zeros_like(state.x)).to(f32),
    }


OUTPUT_KEYS = ("mean", "cov", "valid", "id", "age", "hits", "confirmed", "mean_odom")
