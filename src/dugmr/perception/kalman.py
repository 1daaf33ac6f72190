"""Constant-velocity and coordinated-turn Kalman models on the state (x, y, vx, vy), batched over any leading
dimensions, and the interacting multiple model (IMM) estimator built from them (below).

Model (Bar-Shalom, Li and Kirubarajan 2001, sec. 6.3.3, discrete white noise acceleration)::

    x_{t+dt} = F x_t + w,   F = [[I, dt I], [0, I]],   w ~ N(0, Q),
    Q = accel_std^2 [[dt^4/4 I, dt^3/2 I], [dt^3/2 I, dt^2 I]]
    z_t = H x_t + v,        H = [I, 0],                v ~ N(0, R)

The update uses the standard form ``P = P - K H P`` (ibid. sec. 5.2.3), symmetrised as
``P - (K H P + (K H P)^T) / 2``: exact for the optimal gain and, in the float64 the tracker keeps its state
in, well conditioned for these small systems; a quarter of the Joseph form's products, which mattered once
every track ran two filters (the IMM below).
"""

from __future__ import annotations

import math

import torch


def transition(dt: float, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> torch.Tensor:
    """State transition ``F`` [4, 4] of the constant-velocity model."""
    f = torch.eye(4, dtype=dtype, device=device)
    f[0, 2] = f[1, 3] = dt
    return f


def turn_transition(
    dt: float, omega: float, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu"
) -> torch.Tensor:
    """State transition ``F`` [4, 4] of the coordinated-turn model of the fixed turn rate ``omega`` (rad/s,
    counter-clockwise positive; Bar-Shalom, Li and Kirubarajan 2001, sec. 11.7.1): the velocity turns by
    ``omega dt`` and the position moves along the arc::

        x' = x + sin(w dt)/w vx - (1 - cos(w dt))/w vy,   vx' = cos(w dt) vx - sin(w dt) vy
        y' = y + (1 - cos(w dt))/w vx + sin(w dt)/w vy,   vy' = sin(w dt) vx + cos(w dt) vy

    Linear in the state for a fixed rate; ``omega = 0`` is the constant-velocity :func:`transition`.
    ``1 - cos`` is computed as ``2 sin^2(w dt / 2)`` (no cancellation at small rates)."""
    if omega == 0.0:
        return transition(dt, dtype, device)
    wt = omega * dt
    s, c = math.sin(wt), math.cos(wt)
    a, b = s / omega, 2.0 * math.sin(wt / 2) ** 2 / omega
    return torch.tensor([[1, 0, a, -b], [0, 1, b, a], [0, 0, c, -s], [0, 0, s, c]], dtype=dtype, device=device)


def process_noise(
    dt: float, accel_std: float, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu"
) -> torch.Tensor:
    """White-acceleration process noise ``Q`` [4, 4] (see the module docstring)."""
    q = torch.zeros(4, 4, dtype=dtype, device=device)
    a2 = accel_std**2
    for i in range(2):
        q[i, i] = a2 * dt**4 / 4
        q[i, i + 2] = q[i + 2, i] = a2 * dt**3 / 2
        q[i + 2, i + 2] = a2 * dt**2
    return q


def predict(x: torch.Tensor, p: torch.Tensor, f: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """One prediction step.

    Args:
        x: means [..., 4].
        p: covariances [..., 4, 4].
        f: transition [4, 4].
        q: process noise [4, 4].

    Returns:
        ``(F x, F P F^T + Q)`` with the input shapes.
    """
    x = x @ f.T
    p = f @ p @ f.T + q
    return x, p


def innovation(
    x: torch.Tensor, p: torch.Tensor, z: torch.Tensor, r: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Innovation ``y = z - H x`` [..., 2] and its covariance ``S = H P H^T + R`` [..., 2, 2]."""
    return z - x[..., :2], p[..., :2, :2] + r


def mahalanobis2(y: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """``y^T S^-1 y`` [...] for 2-vectors, by the closed-form 2x2 inverse (exact, no factorisation)."""
    det = s[..., 0, 0] * s[..., 1, 1] - s[..., 0, 1] * s[..., 1, 0]
    y0, y1 = y[..., 0], y[..., 1]
    num = s[..., 1, 1] * y0**2 - (s[..., 0, 1] + s[..., 1, 0]) * y0 * y1 + s[..., 0, 0] * y1**2
    return num / det


def inv2(s: torch.Tensor) -> torch.Tensor:
    """Inverse [..., 2, 2] of 2x2 matrices."""
    det = s[..., 0, 0] * s[..., 1, 1] - s[..., 0, 1] * s[..., 1, 0]
    out = torch.stack(
        [torch.stack([s[..., 1, 1], -s[..., 0, 1]], -1), torch.stack([-s[..., 1, 0], s[..., 0, 0]], -1)], -2
    )
    return out / det[..., None, None]


def update(
    x: torch.Tensor, p: torch.Tensor, z: torch.Tensor, r: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """One measurement update with a position measurement.

    Args:
        x: predicted means [..., 4].
        p: predicted covariances [..., 4, 4].
        z: measured positions [..., 2].
        r: measurement covariances [..., 2, 2].

    Returns:
        Posterior means [..., 4] and covariances [..., 4, 4] (the symmetrised standard form).
    """
    y, s = innovation(x, p, z, r)
    k = p[..., :, :2] @ inv2(s)  # [..., 4, 2] = P H^T S^-1
    x = x + (k @ y[..., None])[..., 0]
    khp = k[..., :, 0:1] * p[..., 0:1, :] + k[..., :, 1:2] * p[..., 1:2, :]  # K H P, the numba kernel's sum order
    p = p - 0.5 * (khp + khp.transpose(-1, -2))
    return x, p


# Interacting multiple model (IMM) ---------------------------------------------------------------------------
#
# Pedestrians walk straight most of the time and turn, stop and start now and then: one white-acceleration
# level either lags behind the manoeuvres (velocity NEES 5-20 in a turn) or inflates the straight walker's
# velocity covariance. The tracker runs K models on the same state: a quiet constant-velocity model, a
# manoeuvre constant-velocity model of a larger acceleration variance (stops, starts), and optionally two
# coordinated-turn models of the fixed rates +omega and -omega (:func:`turn_transition`), each with its own
# ``F_j`` and ``Q_j``. They switch as a Markov chain, ``T[i, j]`` = P(model j at the next scan | model i now)
# (:func:`dugmr.perception.tracking.model_set` builds them from the config). The estimator is the IMM of
# Bar-Shalom, Li and Kirubarajan 2001, sec. 11.6.6 (Blom and Bar-Shalom 1988): each track keeps one estimate
# per model (``xm``, ``pm``) and the model probabilities ``mu``; one cycle is
#   (1) mixing: ``c_j = sum_i T[i, j] mu_i``, ``w_ij = T[i, j] mu_i / c_j``, model j starts from
#       ``x0_j = sum_i w_ij x_i``, ``P0_j = sum_i w_ij (P_i + (x_i - x0_j)(x_i - x0_j)^T)``;
#   (2) a Kalman prediction per model with its own ``F_j``, ``Q_j``; the predicted probabilities are ``c``;
#   (3) a Kalman update per model by the assigned measurement; ``mu_j`` proportional to ``c_j L_j``, ``L_j``
#       the model's Gaussian likelihood of the measurement;
#   (4) the combined estimate by moment matching (:func:`merge`).
# All models share the 4-D state, so the mixing is exact (no state augmentation, no linearisation). The
# combined estimate is the track's ``x``, ``p`` (what the gate and the observations, DUGM's velocity
# covariance included, read); a coasting track keeps the model predictions and the predicted probabilities.
# A model whose predicted probability underflowed to 0 keeps its own estimate in the mixing (``w_jj = 1``).


def merge(xm: torch.Tensor, pm: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Moment matching of the mixture ``sum_j w_j N(xm_j, pm_j)``: means [..., K, 4], covariances
    [..., K, 4, 4], weights [..., K] (summing to 1). Returns ``x = sum_j w_j xm_j`` [..., 4] and
    ``p = sum_j w_j (pm_j + (xm_j - x)(xm_j - x)^T)`` [..., 4, 4]."""
    x = (w[..., None] * xm).sum(-2)
    d = xm - x[..., None, :]
    p = (w[..., None, None] * (pm + d[..., :, None] * d[..., None, :])).sum(-3)
    return x, p


def mix(
    xm: torch.Tensor, pm: torch.Tensor, mu: torch.Tensor, tpm: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """IMM mixing (step 1): the predicted model probabilities ``c`` [..., K] and each model's starting
    estimate ``x0`` [..., K, 4], ``p0`` [..., K, 4, 4] from the model estimates ``xm``, ``pm``, the model
    probabilities ``mu`` [..., K] and the transition matrix ``tpm`` [K, K]."""
    k = tpm.shape[0]
    c = mu @ tpm  # [..., K]
    ok = c > 0.0
    w = tpm * mu[..., :, None] / torch.where(ok, c, torch.ones_like(c))[..., None, :]  # [..., K(i), K(j)]
    eye = torch.eye(k, dtype=w.dtype, device=w.device)
    w = torch.where(ok[..., None, :], w, eye)
    x0 = (w[..., :, :, None] * xm[..., :, None, :]).sum(-3)  # [..., K(j), 4]
    d = xm[..., :, None, :] - x0[..., None, :, :]  # [..., K(i), K(j), 4]
    spread = pm[..., :, None, :, :] + d[..., :, None] * d[..., None, :]  # [..., K(i), K(j), 4, 4]
    p0 = (w[..., None, None] * spread).sum(-4)
    return c, x0, p0


def imm_predict(
    xm: torch.Tensor,
    pm: torch.Tensor,
    mu: torch.Tensor,
    f: torch.Tensor,
    q: torch.Tensor,
    tpm: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """IMM mixing and model-matched prediction (steps 1-2 of the cycle above).

    Args:
        xm: model-conditioned means [..., K, 4].
        pm: model-conditioned covariances [..., K, 4, 4].
        mu: model probabilities [..., K].
        f: the models' transitions [K, 4, 4].
        q: the models' process noise [K, 4, 4].
        tpm: Markov transition matrix [K, K], ``tpm[i, j]`` = P(j next | i now), rows summing to 1.

    Returns:
        The model predictions ``xm``, ``pm``, the predicted model probabilities [..., K], and the combined
        prediction ``x`` [..., 4], ``p`` [..., 4, 4].
    """
    c, x0, p0 = mix(xm, pm, mu, tpm)
    xp = (f * x0[..., None, :]).sum(-1)  # [..., K, 4] = F_j x0_j
    pp = f @ p0 @ f.transpose(-1, -2) + q
    x, p = merge(xp, pp, c)
    return xp, pp, c, x, p


def imm_update(
    xm: torch.Tensor, pm: torch.Tensor, mu: torch.Tensor, z: torch.Tensor, r: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """IMM update (steps 3-4): each model's Kalman update by the position measurement ``z`` [..., 2] with
    covariance ``r`` [..., 2, 2], the posterior model probabilities from the predicted ones ``mu`` [..., K]
    and the models' Gaussian likelihoods, and the combined estimate.

    Returns:
        ``xm`` [..., K, 4], ``pm`` [..., K, 4, 4], the posterior ``mu`` [..., K], ``x`` [..., 4], ``p`` [..., 4, 4].
    """
    zk, rk = z[..., None, :], r[..., None, :, :]
    y, s = innovation(xm, pm, zk, rk)
    det = s[..., 0, 0] * s[..., 1, 1] - s[..., 0, 1] * s[..., 1, 0]
    loglik = -0.5 * (mahalanobis2(y, s) + torch.log(det))  # [..., K], up to the common -ln(2 pi)
    xu, pu = update(xm, pm, zk, rk)
    a = mu * torch.exp(loglik - loglik.max(dim=-1, keepdim=True).values)
    w = a / a.sum(-1, keepdim=True)
    x, p = merge(xu, pu, w)
    return xu, pu, w, x, p


def stationary(tpm: torch.Tensor) -> torch.Tensor:
    """The stationary distribution [K] of the Markov chain ``tpm`` [K, K] (``pi T = pi``, summing to 1): a
    newborn track's model probabilities. Gaussian elimination with partial pivoting in Python floats on
    ``(T^T - I) pi = 0`` with its last equation replaced by ``sum(pi) = 1`` (K is at most a few; a LAPACK
    least-squares solve gave results that differed in the last bit from call to call)."""
    k = tpm.shape[0]
    t = tpm.tolist()
    a = [[t[c][r] - (1.0 if r == c else 0.0) for c in range(k)] + [0.0] for r in range(k - 1)]
    a.append([1.0] * k + [1.0])
    for col in range(k):
        piv = max(range(col, k), key=lambda r: abs(a[r][col]))
        a[col], a[piv] = a[piv], a[col]
        for r in range(k):
            if r != col and a[r][col] != 0.0:
                fac = a[r][col] / a[col][col]
                a[r] = [v - fac * w for v, w in zip(a[r], a[col], strict=True)]
    return torch.tensor([a[r][k] / a[r][r] for r in range(k)], dtype=tpm.dtype, device=tpm.device)
