"""Track rollout, uncertainty propagation and Gaussian rasterisation (paper Eqs. dugm-*).

For track m with robot-frame position p, velocity v and KF covariance P (4 x 4):

* speed-clipped velocity ``v_bar = v min(1, v_cap / |v|)``; predicted centre ``mu(tau) = p + tau v_bar``
  (Eq. dugm-predicted-centre), tau in ``PredictionConfig.taus``;
* motion-aligned basis ``B = [e_par, e_perp]``, ``e_par = v / |v|``; below ``isotropic_speed`` the basis is
  the robot frame and the directional scales are replaced by their geometric means (ours);
* the velocity covariance is scaled by ``s_v`` in that basis before propagation: P is congruence-transformed
  by ``T = blockdiag(I, B diag(sqrt s_v) B^T)`` (ours: cross terms scaled by the square roots, which keeps P
  positive semi-definite);
* constant-velocity propagation of the position block
  ``P_pp(tau) = P_pp + tau (P_pv + P_vp) + tau^2 P_vv``, expressed in the basis:
  ``sigma^2_KF,d(tau) = e_d^T P_pp(tau) e_d``;
* ``sigma~^2_d = sigma^2_KF,d + (sigma_a s^a_d)^2 tau^4 / 4 + eps`` (Eq. dugm-directional-variance),
  clipped to ``[lambda_min, lambda^max_d]`` (Eq. dugm-effective-covariance);
* ``Sigma_eff = B diag(sigma^2_par, sigma^2_perp) B^T`` and, at cell centre g,
  ``delta^2 = (g - mu)^T Sigma_eff^-1 (g - mu)``; ``D(g) = max exp(-delta^2 / 2)`` over the track-time pairs
  with ``delta^2 <= chi2_max``, zero elsewhere (Eq. dugm-gaussian-diffusion).

:func:`rasterize` evaluates each Gaussian only inside the bounding box of its chi2 ellipse and keeps the
minimum ``delta^2`` per cell (the maximum of the exponential, in log space); :func:`rasterize_dense` is the
all-cells torch reference.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch

from dugmr._numba import pack_params, run_chunked
from dugmr.observations.config import GridConfig, PredictionConfig
from dugmr.observations.grid import cell_centres, point_to_cell

try:
    from numba import njit, prange

    NUMBA = True
except ImportError:  # pragma: no cover
    NUMBA = False

# The slots of _dugm_kernel's parameter vector (_dugm_params builds it by name: dugmr._numba.pack_params); the
# kernel reads them through these constants, kept in this file because numba's cache watches only a kernel's
# own source file.
DUGM_PARAMS = (
    "speed_cap", "isotropic_speed", "sigma_a", "eps", "lambda_min", "chi2_max", "s_a_par", "s_a_perp", "s_v_par",
    "s_v_perp", "lambda_max_par", "lambda_max_perp", "iso_s_a", "iso_s_v", "iso_lambda_max",
)
(_SPEED_CAP, _ISOTROPIC_SPEED, _SIGMA_A, _EPS, _LAMBDA_MIN, _CHI2_MAX, _S_A_PAR, _S_A_PERP, _S_V_PAR, _S_V_PERP,
 _LAMBDA_MAX_PAR, _LAMBDA_MAX_PERP, _ISO_S_A, _ISO_S_V, _ISO_LAMBDA_MAX) = range(len(DUGM_PARAMS))


@dataclass
class Gaussians:
    """Predicted Gaussians of M tracks at T times."""

    mu: torch.Tensor  # [B, M, T, 2] robot frame
    e_par: torch.Tensor  # [B, M, 2] unit motion direction (robot x axis in the isotropic branch)
    var_par: torch.Tensor  # [B, M, T] m^2
    var_perp: torch.Tensor  # [B, M, T] m^2
    valid: torch.Tensor  # [B, M] bool


def rollout(mean: torch.Tensor, cfg: PredictionConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(mu [B, M, T, 2], e_par [B, M, 2], isotropic [B, M]) for track means [B, M, 4] (x, y, vx, vy)."""
    v = mean[..., 2:4]
    speed = torch.linalg.vector_norm(v, dim=-1)
    v_bar = v * (cfg.speed_cap / speed.clamp_min(1e-9)).clamp(max=1.0)[..., None]
    taus = torch.tensor(cfg.taus, dtype=mean.dtype, device=mean.device)
    mu = mean[..., None, 0:2] + taus[:, None] * v_bar[..., None, :]
    iso = speed < cfg.isotropic_speed
    e_par = torch.where(
        iso[..., None],
        torch.tensor([1.0, 0.0], dtype=mean.dtype, device=mean.device),
        v / speed.clamp_min(1e-9)[..., None],
    )
    return mu, e_par, iso


def predict(mean: torch.Tensor, cov: torch.Tensor, valid: torch.Tensor, cfg: PredictionConfig) -> Gaussians:
    """DUGM Gaussians from track means [B, M, 4] and covariances [B, M, 4, 4] (see module docstring)."""
    mu, e_par, iso = rollout(mean, cfg)
    e_perp = torch.stack([-e_par[..., 1], e_par[..., 0]], dim=-1)
    basis = torch.stack([e_par, e_perp], dim=-1)  # [B, M, 2, 2], columns e_par, e_perp
    sa_i, sv_i, lm_i = cfg.isotropic
    one = torch.ones_like(iso, dtype=mean.dtype)
    s_v = torch.stack(
        [torch.where(iso, sv_i * one, cfg.s_v[0] * one), torch.where(iso, sv_i * one, cfg.s_v[1] * one)], -1
    )
    s_a = torch.stack(
        [torch.where(iso, sa_i * one, cfg.s_a[0] * one), torch.where(iso, sa_i * one, cfg.s_a[1] * one)], -1
    )
    lam_max = torch.stack(
        [torch.where(iso, lm_i * one, cfg.lambda_max[0] * one), torch.where(iso, lm_i * one, cfg.lambda_max[1] * one)],
        -1,
    )
    # Velocity block scaled in the motion-aligned basis: T_v = B diag(sqrt s_v) B^T.
    t_v = basis @ torch.diag_embed(s_v.sqrt()) @ basis.transpose(-1, -2)
    p_pp = cov[..., 0:2, 0:2]
    p_pv = cov[..., 0:2, 2:4] @ t_v.transpose(-1, -2)
    p_vv = t_v @ cov[..., 2:4, 2:4] @ t_v.transpose(-1, -2)
    taus = torch.tensor(cfg.taus, dtype=mean.dtype, device=mean.device)[:, None, None]  # [T, 1, 1]
    p_tau = (
        p_pp[..., None, :, :]
        + taus * (p_pv + p_pv.transpose(-1, -2))[..., None, :, :]
        + taus**2 * p_vv[..., None, :, :]
    )

    # [B, M, T, 2, 2] -> variances along e_par, e_perp: e^T P e
    def along(e: torch.Tensor) -> torch.Tensor:
        e0, e1 = e[..., None, 0], e[..., None, 1]  # [B, M, 1]
        return p_tau[..., 0, 0] * e0 * e0 + 2 * p_tau[..., 0, 1] * e0 * e1 + p_tau[..., 1, 1] * e1 * e1

    var = torch.stack([along(e_par), along(e_perp)], dim=-1)
    accel = 0.25 * (cfg.sigma_a * s_a[..., None, :]) ** 2 * taus[..., 0] ** 4  # [B, M, T, 2]
    var = (var + accel + cfg.eps).clamp(min=cfg.lambda_min)
    var = torch.minimum(var, lam_max[..., None, :])
    return Gaussians(mu=mu, e_par=e_par, var_par=var[..., 0], var_perp=var[..., 1], valid=valid)


def fixed_inflation(mean: torch.Tensor, valid: torch.Tensor, cfg: PredictionConfig) -> Gaussians:
    """DDGM+FI: the deterministic rollout with the fixed covariance diag(lambda_max) in the motion basis."""
    mu, e_par, iso = rollout(mean, cfg)
    lm_i = cfg.isotropic[2]
    t = mu.shape[-2]
    iso_t = torch.full(iso.shape, lm_i, dtype=mean.dtype, device=mean.device)
    var_par = torch.where(iso, iso_t, torch.full_like(iso_t, cfg.lambda_max[0]))[..., None].expand(*iso.shape, t)
    var_perp = torch.where(iso, iso_t, torch.full_like(iso_t, cfg.lambda_max[1]))[..., None].expand(*iso.shape, t)
    return Gaussians(mu=mu, e_par=e_par, var_par=var_par.contiguous(), var_perp=var_perp.contiguous(), valid=valid)


def rasterize_dense(g: Gaussians, grid: GridConfig, chi2_max: float) -> torch.Tensor:
    """Reference D_t [B, N, N]: every valid Gaussian at every cell (memory K*T*N*N for K valid tracks; tests
    and non-CPU devices). Only valid tracks are evaluated (most of the tracker's 96 slots are empty), then
    the per-track maxima are reduced into their environment's grid: the same maximum as over all slots."""
    b, n = g.mu.shape[0], grid.size
    env, slot = torch.nonzero(g.valid, as_tuple=True)
    out = torch.zeros(b, n * n, dtype=g.mu.dtype, device=g.mu.device)
    if env.numel() == 0:
        return out.reshape(b, n, n)
    cells = cell_centres(grid, g.mu.device).to(g.mu.dtype).reshape(1, 1, -1, 2)  # [1, 1, NN, 2]
    mu = g.mu[env, slot]  # [K, T, 2]
    d = cells - mu[:, :, None, :]  # [K, T, NN, 2]
    e_par = g.e_par[env, slot][:, None, None, :]
    a_par = (d * e_par).sum(-1)
    a_perp = d[..., 1] * e_par[..., 0] - d[..., 0] * e_par[..., 1]
    delta2 = a_par**2 / g.var_par[env, slot][..., None] + a_perp**2 / g.var_perp[env, slot][..., None]
    val = torch.where(delta2 <= chi2_max, torch.exp(-0.5 * delta2), torch.zeros_like(delta2)).amax(dim=1)
    out.scatter_reduce_(0, env[:, None].expand_as(val), val, reduce="amax")  # zeros stay where nothing is
    return out.reshape(b, n, n)


if NUMBA:

    @njit(cache=True, inline="always")
    def _splat(best, box, mx, my, ex, ey, vp, vq, n, res, chi2):  # pragma: no cover
        """Lower ``best`` (min delta^2 per cell) with one Gaussian, visiting only cells in its chi2 ellipse;
        ``box`` (row0, row1, col0, col1) grows to cover the cells visited."""
        half = n / 2.0
        inv_res = 1.0 / res
        # Inverse covariance in (x, y): B diag(1/vp, 1/vq) B^T.
        ia = ex * ex / vp + ey * ey / vq
        ib = ex * ey * (1.0 / vp - 1.0 / vq)
        ic = ey * ey / vp + ex * ex / vq
        inv_ic = 1.0 / ic
        # Rows whose centre line crosses the ellipse: |dx| <= sqrt(chi2 Sigma_xx).
        ext_x = math.sqrt(chi2 * (vp * ex * ex + vq * ey * ey))
        r0 = max(0, int(math.floor(half - (mx + ext_x) * inv_res)) - 1)
        r1 = min(n - 1, int(math.floor(half - (mx - ext_x) * inv_res)) + 1)
        ext_y = math.sqrt(chi2 * (vp * ey * ey + vq * ex * ex))  # the ellipse's column extent, for ``box``
        if r0 <= r1:
            box[0] = min(box[0], r0)
            box[1] = max(box[1], r1)
            box[2] = min(box[2], max(0, int(math.floor(half - 0.5 - (my + ext_y) * inv_res)) - 1))
            box[3] = max(box[3], min(n - 1, int(math.ceil(half - 0.5 - (my - ext_y) * inv_res)) + 1))
        for r in range(r0, r1 + 1):
            gx = (half - 0.5 - r) * res - mx
            disc = ib * ib * gx * gx - ic * (ia * gx * gx - chi2)
            if disc < 0.0:
                continue
            sq = math.sqrt(disc)
            lo = (-ib * gx - sq) * inv_ic  # dy interval inside the ellipse on this row
            hi = (-ib * gx + sq) * inv_ic
            # one cell of margin each side: cells outside the ellipse have delta^2 > chi2 and are cut later
            c0 = max(0, int(math.floor(half - 0.5 - (my + hi) * inv_res)) - 1)
            c1 = min(n - 1, int(math.ceil(half - 0.5 - (my + lo) * inv_res)) + 1)
            qa = ia * gx * gx
            qb = 2.0 * ib * gx
            for c in range(c0, c1 + 1):  # branch-free: the loop vectorises
                gy = (half - 0.5 - c) * res - my
                best[r, c] = min(best[r, c], qa + gy * (qb + ic * gy))

    @njit(cache=True, inline="always")
    def _composite(best, box, out, b, ch, chi2):  # pragma: no cover
        """``out[b, ch] = max(out[b, ch], exp(-delta^2 / 2))`` where ``delta^2 <= chi2`` inside ``box``; resets
        ``best`` there to inf and ``box`` to empty. Called per track: the maximum over tracks is the same
        in any grouping, and one track's box is much smaller than the union of an environment's."""
        for r in range(box[0], box[1] + 1):
            for c in range(box[2], box[3] + 1):
                d2 = best[r, c]
                if d2 <= chi2:
                    v = math.exp(-0.5 * d2)
                    if v > out[b, ch, r, c]:
                        out[b, ch, r, c] = v
                best[r, c] = math.inf
        box[0] = best.shape[0]
        box[1] = -1
        box[2] = best.shape[0]
        box[3] = -1

    @njit(cache=True)
    def _raster_kernel(first, stride, mu, e_par, var_par, var_perp, valid, n, res, chi2, out, ch):  # pragma: no cover
        """Environments ``first, first + stride, ...`` (see :func:`dugmr._numba.run_chunked`)."""
        n_env, n_trk, n_t = mu.shape[0], mu.shape[1], mu.shape[2]
        best = np.full((n, n), np.inf)
        box = np.array([n, -1, n, -1])
        for b in range(first, n_env, stride):
            for m in range(n_trk):
                if not valid[b, m]:
                    continue
                for t in range(n_t):
                    _splat(
                        best,
                        box,
                        mu[b, m, t, 0],
                        mu[b, m, t, 1],
                        e_par[b, m, 0],
                        e_par[b, m, 1],
                        var_par[b, m, t],
                        var_perp[b, m, t],
                        n,
                        res,
                        chi2,
                    )
                _composite(best, box, out, b, ch, chi2)

    @njit(cache=True)
    def _dugm_kernel(first, stride, mean, cov, valid, taus, prm, n, res, out, ch):  # pragma: no cover
        """predict() and rasterize() fused: the same equations, evaluated per track and tau in place;
        composited into channel ``ch`` of ``out`` [B, C, N, N] by maximum (zeros: D_t alone; S_t: C_t).
        Environments ``first, first + stride, ...`` (see :func:`dugmr._numba.run_chunked`)."""
        cap, iso_v, sig_a, eps = prm[_SPEED_CAP], prm[_ISOTROPIC_SPEED], prm[_SIGMA_A], prm[_EPS]
        lmin, chi2 = prm[_LAMBDA_MIN], prm[_CHI2_MAX]
        n_env, n_trk = mean.shape[0], mean.shape[1]
        best = np.full((n, n), np.inf)
        box = np.array([n, -1, n, -1])
        for b in range(first, n_env, stride):
            for m in range(n_trk):
                if not valid[b, m]:
                    continue
                px, py, vx, vy = np.float64(mean[b, m, 0]), np.float64(mean[b, m, 1]), mean[b, m, 2], mean[b, m, 3]
                vx, vy = np.float64(vx), np.float64(vy)
                sp = math.sqrt(vx * vx + vy * vy)
                k = min(1.0, cap / max(sp, 1e-9))
                if sp < iso_v:
                    ex, ey = 1.0, 0.0
                    sa_p, sv_p, lm_p = prm[_ISO_S_A], prm[_ISO_S_V], prm[_ISO_LAMBDA_MAX]
                    sa_q, sv_q, lm_q = sa_p, sv_p, lm_p
                else:
                    ex, ey = vx / max(sp, 1e-9), vy / max(sp, 1e-9)
                    sa_p, sa_q, sv_p, sv_q = prm[_S_A_PAR], prm[_S_A_PERP], prm[_S_V_PAR], prm[_S_V_PERP]
                    lm_p, lm_q = prm[_LAMBDA_MAX_PAR], prm[_LAMBDA_MAX_PERP]
                qx, qy = -ey, ex
                # T_v = sqrt(sv_p) e e^T + sqrt(sv_q) q q^T (symmetric)
                a_p, a_q = math.sqrt(sv_p), math.sqrt(sv_q)
                t00 = a_p * ex * ex + a_q * qx * qx
                t01 = a_p * ex * ey + a_q * qx * qy
                t11 = a_p * ey * ey + a_q * qy * qy
                c = cov[b, m]
                c00, c01, c11 = np.float64(c[0, 0]), np.float64(c[0, 1]), np.float64(c[1, 1])
                c02, c03, c12, c13 = np.float64(c[0, 2]), np.float64(c[0, 3]), np.float64(c[1, 2]), np.float64(c[1, 3])
                c22, c23, c32, c33 = np.float64(c[2, 2]), np.float64(c[2, 3]), np.float64(c[3, 2]), np.float64(c[3, 3])
                # P_pv T^T (T symmetric): rows x, y
                pv00 = c02 * t00 + c03 * t01
                pv01 = c02 * t01 + c03 * t11
                pv10 = c12 * t00 + c13 * t01
                pv11 = c12 * t01 + c13 * t11
                # T P_vv T
                w00 = t00 * c22 + t01 * c32
                w01 = t00 * c23 + t01 * c33
                w10 = t01 * c22 + t11 * c32
                w11 = t01 * c23 + t11 * c33
                vv00 = w00 * t00 + w01 * t01
                vv01 = w00 * t01 + w01 * t11
                vv11 = w10 * t01 + w11 * t11
                for ti in range(taus.shape[0]):
                    tau = taus[ti]
                    p00 = c00 + tau * 2.0 * pv00 + tau * tau * vv00
                    p01 = c01 + tau * (pv01 + pv10) + tau * tau * vv01
                    p11 = c11 + tau * 2.0 * pv11 + tau * tau * vv11
                    acc = 0.25 * sig_a * sig_a * tau**4
                    vp = ex * ex * p00 + 2.0 * ex * ey * p01 + ey * ey * p11 + acc * sa_p * sa_p + eps
                    vq = qx * qx * p00 + 2.0 * qx * qy * p01 + qy * qy * p11 + acc * sa_q * sa_q + eps
                    vp = min(max(vp, lmin), lm_p)
                    vq = min(max(vq, lmin), lm_q)
                    _splat(best, box, px + tau * k * vx, py + tau * k * vy, ex, ey, vp, vq, n, res, chi2)
                _composite(best, box, out, b, ch, chi2)


if NUMBA:

    @njit(parallel=True, cache=True)
    def _raster_parallel(chunks, mu, e_par, var_par, var_perp, valid, n, res, chi2, out, ch):  # pragma: no cover
        for t in prange(chunks):
            _raster_kernel(t, chunks, mu, e_par, var_par, var_perp, valid, n, res, chi2, out, ch)

    @njit(parallel=True, cache=True)
    def _dugm_parallel(chunks, mean, cov, valid, taus, prm, n, res, out, ch):  # pragma: no cover
        for t in prange(chunks):
            _dugm_kernel(t, chunks, mean, cov, valid, taus, prm, n, res, out, ch)


def _out_array(out: torch.Tensor | None, channel: int, b: int, n: int) -> np.ndarray:
    """The contiguous float32 grid [B, C, N, N] whose ``channel`` is composited into (zeros [B, 1, N, N] when
    ``out`` is None). Whole grids, not channel views, reach the kernels: strided views compile to slower code."""
    t = torch.zeros(b, 1, n, n, dtype=torch.float32) if out is None else out
    if (
        t.dtype != torch.float32
        or t.device.type != "cpu"
        or t.dim() != 4
        or (t.shape[0], t.shape[2], t.shape[3]) != (b, n, n)
        or not 0 <= channel < t.shape[1]
        or not t.is_contiguous()
    ):
        raise ValueError(
            f"out must be a contiguous float32 CPU grid [{b}, C, {n}, {n}] with channel < C; "
            f"got {t.dtype} {tuple(t.shape)}, channel {channel}"
        )
    return t.numpy()


def rasterize(
    g: Gaussians,
    grid: GridConfig,
    chi2_max: float,
    backend: str = "auto",
    out: torch.Tensor | None = None,
    channel: int = 0,
) -> torch.Tensor:
    """D_t [B, N, N] float32 (see module docstring); numba windowed kernel on CPU, dense torch otherwise.

    With ``out`` (a float32 grid [B, C, N, N]) channel ``channel`` becomes ``max(out[:, channel], D_t)`` in
    place (e.g. C_t from S_t) and is returned.
    """
    use_numba = backend == "numba" or (backend == "auto" and NUMBA and g.mu.device.type == "cpu")
    if not use_numba:
        d = rasterize_dense(g, grid, chi2_max).float()
        if out is None:
            return d
        out[:, channel] = torch.maximum(out[:, channel], d.to(out.device))
        return out[:, channel]
    if not NUMBA:
        raise RuntimeError("observation backend 'numba' requested but numba is not installed")
    b, n = g.mu.shape[0], grid.size
    res = _out_array(out, channel, b, n)

    def a(t: torch.Tensor) -> np.ndarray:
        return t.detach().to(torch.float64).contiguous().numpy()

    run_chunked(
        _raster_kernel,
        _raster_parallel,
        b,
        a(g.mu),
        a(g.e_par),
        a(g.var_par),
        a(g.var_perp),
        g.valid.contiguous().numpy(),
        n,
        float(grid.resolution),
        float(chi2_max),
        res,
        channel,
    )
    return torch.from_numpy(res)[:, channel]


def rasterize_centres(mu: torch.Tensor, valid: torch.Tensor, grid: GridConfig) -> torch.Tensor:
    """DDGM support [B, N, N]: 1 in the cell containing each predicted centre, 0 elsewhere."""
    b, n = mu.shape[0], grid.size
    row, col, inside = point_to_cell(mu, grid)  # [B, M, T]
    keep = inside & valid[..., None]
    flat = torch.where(keep, row * n + col, torch.zeros_like(row)).reshape(b, -1)
    out = torch.zeros(b, n * n, dtype=torch.float32, device=mu.device)
    out.scatter_reduce_(1, flat, keep.reshape(b, -1).float(), reduce="amax")
    return out.reshape(b, n, n)


def dugm_map(
    mean: torch.Tensor,
    cov: torch.Tensor,
    valid: torch.Tensor,
    cfg: PredictionConfig,
    grid: GridConfig,
    backend: str = "auto",
    out: torch.Tensor | None = None,
    channel: int = 0,
) -> torch.Tensor:
    """D_t [B, N, N] float32 for DUGM: the fused numba kernel on CPU, else :func:`predict` + :func:`rasterize`.

    With ``out`` (a float32 grid [B, C, N, N]) channel ``channel`` becomes ``max(out[:, channel], D_t)`` in
    place: C_t from S_t (Eq. dugm-visible-cost-main).
    """
    use_numba = backend == "numba" or (backend == "auto" and NUMBA and mean.device.type == "cpu")
    if not use_numba:
        return rasterize(predict(mean, cov, valid, cfg), grid, cfg.chi2_max, "torch", out=out, channel=channel)
    if not NUMBA:
        raise RuntimeError("observation backend 'numba' requested but numba is not installed")
    b, n = mean.shape[0], grid.size
    res = _out_array(out, channel, b, n)

    def a(t: torch.Tensor) -> np.ndarray:  # float32 or float64 as given: the kernel widens each value
        t = t.detach()
        return (t if t.dtype in (torch.float32, torch.float64) else t.double()).contiguous().numpy()

    run_chunked(
        _dugm_kernel,
        _dugm_parallel,
        b,
        a(mean),
        a(cov),
        valid.contiguous().numpy(),
        _taus(tuple(cfg.taus)),
        _dugm_params(cfg),
        n,
        float(grid.resolution),
        res,
        channel,
    )
    return torch.from_numpy(res)[:, channel]


@functools.lru_cache(maxsize=16)
def _taus(taus: tuple[float, ...]) -> np.ndarray:
    return np.asarray(taus, dtype=np.float64)


def _dugm_params(cfg: PredictionConfig) -> np.ndarray:
    """The constants of ``_dugm_kernel`` in ``DUGM_PARAMS`` order (``*_par`` / ``*_perp``: the two directional
    scales, ``iso_*``: the isotropic branch's, :attr:`PredictionConfig.isotropic`)."""
    sa_i, sv_i, lm_i = cfg.isotropic
    values = {
        "speed_cap": cfg.speed_cap, "isotropic_speed": cfg.isotropic_speed, "sigma_a": cfg.sigma_a, "eps": cfg.eps,
        "lambda_min": cfg.lambda_min, "chi2_max": cfg.chi2_max, "s_a_par": cfg.s_a[0], "s_a_perp": cfg.s_a[1],
        "s_v_par": cfg.s_v[0], "s_v_perp": cfg.s_v[1], "lambda_max_par": cfg.lambda_max[0],
        "lambda_max_perp": cfg.lambda_max[1], "iso_s_a": sa_i, "iso_s_v": sv_i, "iso_lambda_max": lm_i,
    }
    return pack_params(DUGM_PARAMS, values, "dugm parameters")
