"""The constant-velocity Kalman filter: a hand-computed step and a float64 numpy reference."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dugmr.perception import kalman

DT = 0.1


def test_transition_and_process_noise_by_hand():
    f = kalman.transition(DT)
    assert torch.equal(f, torch.tensor([[1, 0, DT, 0], [0, 1, 0, DT], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=f.dtype))
    q = kalman.process_noise(DT, 2.0)
    a2 = 4.0
    # Discrete white acceleration: G = [dt^2 / 2, dt], Q = a^2 G G^T per axis, axes independent.
    expect = np.zeros((4, 4))
    for i in range(2):
        expect[i, i] = a2 * DT**4 / 4
        expect[i, i + 2] = expect[i + 2, i] = a2 * DT**3 / 2
        expect[i + 2, i + 2] = a2 * DT**2
    np.testing.assert_allclose(q.numpy(), expect, rtol=0, atol=1e-15)


def test_one_predict_update_step_by_hand():
    x = torch.tensor([1.0, 2.0, 0.5, -0.5], dtype=torch.float64)
    p = torch.eye(4, dtype=torch.float64)
    f, q = kalman.transition(DT), kalman.process_noise(DT, 1.0)
    x1, p1 = kalman.predict(x, p, f, q)
    # Per axis: P' = [[1 + dt^2 + dt^4/4, dt + dt^3/2], [dt + dt^3/2, 1 + dt^2]].
    a = 1 + DT**2 + DT**4 / 4
    b = DT + DT**3 / 2
    c = 1 + DT**2
    np.testing.assert_allclose(x1.numpy(), [1.05, 1.95, 0.5, -0.5], atol=1e-15)
    np.testing.assert_allclose(p1[:2, :2].numpy(), np.diag([a, a]), atol=1e-15)
    np.testing.assert_allclose(p1[0, 2].item(), b, atol=1e-15)
    np.testing.assert_allclose(p1[2, 2].item(), c, atol=1e-15)

    z = torch.tensor([1.25, 1.85], dtype=torch.float64)
    r = 0.04 * torch.eye(2, dtype=torch.float64)
    x2, p2 = kalman.update(x1, p1, z, r)
    s = a + 0.04
    k_pos, k_vel = a / s, b / s
    y = np.array([1.25 - 1.05, 1.85 - 1.95])
    np.testing.assert_allclose(x2[:2].numpy(), [1.05 + k_pos * y[0], 1.95 + k_pos * y[1]], atol=1e-14)
    np.testing.assert_allclose(x2[2:].numpy(), [0.5 + k_vel * y[0], -0.5 + k_vel * y[1]], atol=1e-14)
    # The symmetrised standard form, by hand.
    np.testing.assert_allclose(p2[0, 0].item(), a - a * a / s, atol=1e-14)
    np.testing.assert_allclose(p2[0, 2].item(), b - a * b / s, atol=1e-14)
    np.testing.assert_allclose(p2[2, 2].item(), c - b * b / s, atol=1e-14)
    np.testing.assert_allclose(p2[0, 1].item(), 0.0, atol=1e-15)


def _numpy_kf(x0, p0, steps, dt, accel):
    """Plain float64 textbook filter (matrix inverse, standard covariance update)."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt
    g = np.array([[dt**2 / 2, 0], [0, dt**2 / 2], [dt, 0], [0, dt]])
    q = accel**2 * g @ g.T
    h = np.hstack([np.eye(2), np.zeros((2, 2))])
    x, p = x0.copy(), p0.copy()
    out = []
    for z, r in steps:
        x, p = f @ x, f @ p @ f.T + q
        if z is not None:
            s = h @ p @ h.T + r
            k = p @ h.T @ np.linalg.inv(s)
            x = x + k @ (z - h @ x)
            p = (np.eye(4) - k @ h) @ p
        out.append((x.copy(), p.copy()))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_numpy_reference_on_random_sequences(seed):
    rng = np.random.default_rng(seed)
    batch, length = 5, 40
    accel = 0.8
    x0 = rng.normal(size=(batch, 4))
    a = rng.normal(size=(batch, 4, 4))
    p0 = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(4)
    zs = rng.normal(size=(length, batch, 2)) * 2
    rs = []
    for _ in range(length):
        m = rng.normal(size=(batch, 2, 2)) * 0.1
        rs.append(m @ m.transpose(0, 2, 1) + 0.01 * np.eye(2))
    has_z = rng.random((length, batch)) < 0.7  # occlusions: prediction only
    f, q = kalman.transition(DT), kalman.process_noise(DT, accel)
    x, p = torch.from_numpy(x0), torch.from_numpy(p0)
    got = []
    for t in range(length):
        x, p = kalman.predict(x, p, f, q)
        xu, pu = kalman.update(x, p, torch.from_numpy(zs[t]), torch.from_numpy(rs[t]))
        m = torch.from_numpy(has_z[t])
        x = torch.where(m[:, None], xu, x)
        p = torch.where(m[:, None, None], pu, p)
        got.append((x.numpy().copy(), p.numpy().copy()))
    for i in range(batch):
        ref = _numpy_kf(x0[i], p0[i], [(zs[t, i] if has_z[t, i] else None, rs[t][i]) for t in range(length)], DT, accel)
        for t in range(length):
            np.testing.assert_allclose(got[t][0][i], ref[t][0], rtol=1e-9, atol=1e-10)
            np.testing.assert_allclose(got[t][1][i], ref[t][1], rtol=1e-8, atol=1e-10)


def test_mahalanobis_and_inverse():
    rng = np.random.default_rng(3)
    m = rng.normal(size=(6, 2, 2))
    s = torch.from_numpy(m @ m.transpose(0, 2, 1) + 0.1 * np.eye(2))
    y = torch.from_numpy(rng.normal(size=(6, 2)))
    d2 = kalman.mahalanobis2(y, s)
    ref = torch.einsum("bi,bij,bj->b", y, torch.linalg.inv(s), y)
    torch.testing.assert_close(d2, ref)
    torch.testing.assert_close(kalman.inv2(s), torch.linalg.inv(s))


def test_covariance_grows_while_only_predicting():
    f, q = kalman.transition(DT), kalman.process_noise(DT, 0.6)
    x, p = torch.zeros(4, dtype=torch.float64), 0.01 * torch.eye(4, dtype=torch.float64)
    traces = []
    for _ in range(10):
        x, p = kalman.predict(x, p, f, q)
        traces.append(torch.trace(p[:2, :2]).item())
    assert all(b > a for a, b in zip(traces, traces[1:], strict=False))


# The interacting multiple model (IMM) -------------------------------------------------------------------------


def test_turn_transition_by_hand():
    omega = 1.3
    f = kalman.turn_transition(DT, omega).numpy()
    w = omega * DT
    s, c = np.sin(w), np.cos(w)
    a, b = s / omega, (1 - c) / omega
    expect = np.array([[1, 0, a, -b], [0, 1, b, a], [0, 0, c, -s], [0, 0, s, c]])
    np.testing.assert_allclose(f, expect, rtol=1e-14, atol=1e-16)
    # omega -> 0 recovers the constant-velocity model (and 0 is it exactly)
    assert torch.equal(kalman.turn_transition(DT, 0.0), kalman.transition(DT))
    np.testing.assert_allclose(kalman.turn_transition(DT, 1e-7).numpy(), kalman.transition(DT).numpy(), atol=1e-8)
    # -omega is the mirror image: the inverse rotation of the velocity
    fm = kalman.turn_transition(DT, -omega).numpy()
    np.testing.assert_allclose(fm[2:, 2:], f[2:, 2:].T, atol=1e-16)


def test_turn_model_predicts_a_point_on_the_circle():
    # Independent truth: uniform circular motion of speed v and rate omega about a known centre.
    v, omega, n = 1.2, np.radians(90.0), 37
    radius = v / omega
    centre = np.array([2.0, -1.0])
    th0 = 0.3  # the walker's angle on the circle; its heading is th0 + pi/2 (counter-clockwise)
    start = [*(centre + radius * np.array([np.cos(th0), np.sin(th0)])), -v * np.sin(th0), v * np.cos(th0)]
    x = torch.tensor(start, dtype=torch.float64)
    f = kalman.turn_transition(DT, omega)
    for _ in range(n):
        x = f @ x
    th = th0 + omega * DT * n
    want = [*(centre + radius * np.array([np.cos(th), np.sin(th)])), -v * np.sin(th), v * np.cos(th)]
    np.testing.assert_allclose(x.numpy(), want, rtol=0, atol=1e-12)


def _numpy_imm(xm, pm, probs, steps, fs, qs, trans):
    """Textbook IMM (Bar-Shalom, Li and Kirubarajan 2001, sec. 11.6.6) in float64 numpy: the general mixing
    formulas with the transition matrix ``trans[i, j]`` = P(j next | i now), matrix inverses, the standard
    covariance update and scipy's Gaussian density for the likelihoods. ``fs``, ``qs``: per model."""
    from scipy.stats import multivariate_normal

    k = len(fs)
    h = np.hstack([np.eye(2), np.zeros((2, 2))])
    xm, pm, probs = [v.copy() for v in xm], [v.copy() for v in pm], np.array(probs, dtype=float)
    out = []
    for z, r in steps:
        c = probs @ trans
        mix = trans * probs[:, None] / c[None, :]  # mix[i, j] = P(i before | j now)
        x0 = [sum(mix[i, j] * xm[i] for i in range(k)) for j in range(k)]
        p0 = [sum(mix[i, j] * (pm[i] + np.outer(xm[i] - x0[j], xm[i] - x0[j])) for i in range(k)) for j in range(k)]
        xm = [fs[j] @ x0[j] for j in range(k)]
        pm = [fs[j] @ p0[j] @ fs[j].T + qs[j] for j in range(k)]
        probs = c
        if z is not None:
            lik = np.empty(k)
            for j in range(k):
                s = h @ pm[j] @ h.T + r
                lik[j] = multivariate_normal(h @ xm[j], s).pdf(z)
                gain = pm[j] @ h.T @ np.linalg.inv(s)
                xm[j] = xm[j] + gain @ (z - h @ xm[j])
                pm[j] = (np.eye(4) - gain @ h) @ pm[j]
            probs = c * lik / (c * lik).sum()
        x = sum(probs[j] * xm[j] for j in range(k))
        p = sum(probs[j] * (pm[j] + np.outer(xm[j] - x, xm[j] - x)) for j in range(k))
        out.append((x, p, probs.copy(), [v.copy() for v in xm], [v.copy() for v in pm]))
    return out


def _models(turn_rate=0.0, manoeuvre=2.5, p_enter=0.03, p_leave=0.15, t_enter=0.02, t_leave=0.1, quiet=0.2):
    """``(F [K, 4, 4], Q [K, 4, 4], T [K, K])`` of the tracker's model set (tracking.model_set) for these values."""
    from dugmr.perception.config import tracker_config
    from dugmr.perception.tracking import model_set

    cfg = tracker_config(
        {"dt": DT, "kalman": {"accel_std": quiet, "manoeuvre_accel_std": manoeuvre, "manoeuvre_enter": p_enter,
                              "manoeuvre_leave": p_leave, "turn_rate": turn_rate, "turn_enter": t_enter,
                              "turn_leave": t_leave, "turn_accel_std": 0.4}}
    )
    return model_set(cfg)


MODEL_SETS = {"cv2": {}, "turns4": {"turn_rate": 100.0}, "turns3": {"turn_rate": 60.0, "manoeuvre": 0.0}}


def _random_imm_inputs(seed, k=2, batch=4, length=30):
    rng = np.random.default_rng(seed)
    xm = rng.normal(size=(batch, k, 4))
    a = rng.normal(size=(batch, k, 4, 4))
    pm = a @ a.swapaxes(-1, -2) + 0.1 * np.eye(4)
    mu = rng.dirichlet(np.ones(k), batch)
    zs = rng.normal(size=(length, batch, 2))
    rs = np.empty((length, batch, 2, 2))
    for t in range(length):
        m = rng.normal(size=(batch, 2, 2)) * 0.1
        rs[t] = m @ m.swapaxes(-1, -2) + 0.01 * np.eye(2)
    has_z = rng.random((length, batch)) < 0.7
    return xm, pm, mu, zs, rs, has_z


def _torch_imm(xm, pm, mu, zs, rs, has_z, f, q, tpm):
    xm, pm, mu = torch.from_numpy(xm), torch.from_numpy(pm), torch.from_numpy(mu)
    got = []
    for t in range(zs.shape[0]):
        xm, pm, mu, x, p = kalman.imm_predict(xm, pm, mu, f, q, tpm)
        xu = kalman.imm_update(xm, pm, mu, torch.from_numpy(zs[t]), torch.from_numpy(rs[t]))
        m = torch.from_numpy(has_z[t])
        xm, pm, mu, x, p = (
            torch.where(m.reshape(-1, *[1] * (a.dim() - 1)), a, b) for a, b in zip(xu, (xm, pm, mu, x, p), strict=True)
        )
        got.append(tuple(v.numpy().copy() for v in (x, p, mu, xm, pm)))
    return got


@pytest.mark.parametrize("models", list(MODEL_SETS))
@pytest.mark.parametrize("seed", [0, 1])
def test_imm_matches_a_textbook_numpy_imm(seed, models):
    f, q, tpm = _models(**MODEL_SETS[models])
    xm, pm, mu, zs, rs, has_z = _random_imm_inputs(seed, k=f.shape[0])
    got = _torch_imm(xm, pm, mu, zs, rs, has_z, f, q, tpm)
    fs, qs = list(f.numpy()), list(q.numpy())
    for i in range(xm.shape[0]):
        steps = [(zs[t, i] if has_z[t, i] else None, rs[t, i]) for t in range(zs.shape[0])]
        ref = _numpy_imm(list(xm[i]), list(pm[i]), mu[i], steps, fs, qs, tpm.numpy())
        for t, (x, p, m, xs, ps) in enumerate(ref):
            np.testing.assert_allclose(got[t][0][i], x, rtol=1e-8, atol=1e-9)
            np.testing.assert_allclose(got[t][1][i], p, rtol=1e-7, atol=1e-9)
            np.testing.assert_allclose(got[t][2][i], m, rtol=1e-7, atol=1e-12)
            np.testing.assert_allclose(got[t][3][i], np.stack(xs), rtol=1e-8, atol=1e-9)
            np.testing.assert_allclose(got[t][4][i], np.stack(ps), rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("models", list(MODEL_SETS))
def test_model_probabilities_sum_to_one(models):
    f, q, tpm = _models(**MODEL_SETS[models])
    k = f.shape[0]
    np.testing.assert_allclose(tpm.sum(dim=1).numpy(), 1.0, atol=1e-15)
    assert (tpm >= 0).all()
    prior = kalman.stationary(tpm)
    np.testing.assert_allclose((prior @ tpm).numpy(), prior.numpy(), atol=1e-14)
    np.testing.assert_allclose(prior.sum().item(), 1.0, atol=1e-14)
    xm, pm, mu, zs, rs, has_z = _random_imm_inputs(4, k=k)
    for t, (_, _, m, _, _) in enumerate(_torch_imm(xm, pm, mu, zs, rs, has_z, f, q, tpm)):
        np.testing.assert_allclose(m.sum(-1), 1.0, atol=1e-12, err_msg=str(t))
        assert (m >= 0).all()


def test_model_set_structure():
    f, q, tpm = _models(turn_rate=90.0, p_enter=0.03, p_leave=0.15, t_enter=0.02, t_leave=0.1)
    assert f.shape == (4, 4, 4) and q.shape == (4, 4, 4)
    torch.testing.assert_close(f[0], kalman.transition(DT))
    torch.testing.assert_close(f[1], kalman.transition(DT))
    torch.testing.assert_close(f[2], kalman.turn_transition(DT, np.radians(90.0)))
    torch.testing.assert_close(f[3], kalman.turn_transition(DT, -np.radians(90.0)))
    torch.testing.assert_close(q[2], kalman.process_noise(DT, 0.4))
    want = np.array(
        [[1 - 0.03 - 0.04, 0.03, 0.02, 0.02], [0.15, 0.85, 0, 0], [0.1, 0, 0.9, 0], [0.1, 0, 0, 0.9]]
    )
    np.testing.assert_allclose(tpm.numpy(), want, atol=1e-15)
    # both off: one constant-velocity model
    f1, _, t1 = _models(manoeuvre=0.0)
    assert f1.shape[0] == 1 and torch.equal(t1, torch.ones(1, 1, dtype=torch.float64))


def test_imm_with_equal_models_is_the_constant_velocity_filter():
    # Both models alike: mixing and merging change nothing, the IMM is one Kalman filter whatever mu does.
    xm, pm, mu, zs, rs, has_z = _random_imm_inputs(5, batch=3)
    xm[:, 1], pm[:, 1] = xm[:, 0], pm[:, 0]
    f = kalman.transition(DT).expand(2, 4, 4)
    q = kalman.process_noise(DT, 0.7).expand(2, 4, 4)
    tpm = torch.tensor([[0.95, 0.05], [0.2, 0.8]], dtype=torch.float64)
    got = _torch_imm(xm, pm, mu, zs, rs, has_z, f, q, tpm)
    for i in range(3):
        ref = _numpy_kf(xm[i, 0], pm[i, 0], [(zs[t, i] if has_z[t, i] else None, rs[t, i]) for t in range(30)], DT, 0.7)
        for t in range(30):
            np.testing.assert_allclose(got[t][0][i], ref[t][0], rtol=1e-9, atol=1e-10)
            np.testing.assert_allclose(got[t][1][i], ref[t][1], rtol=1e-8, atol=1e-10)


def _walk_and_turn(seed, n=200, rate_deg=90.0, turn_steps=10):
    """A walker at 1.2 m/s: 3 s straight, a turn of ``rate_deg`` deg/s for ``turn_steps`` scans (counter-clockwise),
    3 s straight; noisy positions at 10 Hz."""
    rng = np.random.default_rng(seed)
    speed = 1.2
    total = np.radians(rate_deg) * DT * turn_steps
    heading = np.concatenate([np.zeros(30), np.linspace(0, 1, turn_steps + 1)[1:] * total, np.full(30, total)])
    heading = heading[None, :] + rng.uniform(-np.pi, np.pi, (n, 1))
    vel = speed * np.stack([np.cos(heading), np.sin(heading)], -1)  # [n, T, 2]
    pos = np.cumsum(vel * DT, axis=1)
    z = pos + rng.normal(0.0, 0.03, pos.shape)
    return z, vel


def _run_imm(z, vel, f, q, tpm, quiet_q):
    """The IMM and the quiet constant-velocity filter alone on the walkers: per step the mean squared velocity
    error, the mean velocity NEES, and the mean model probabilities [K]."""
    n, steps = z.shape[:2]
    k = f.shape[0]
    r = torch.full((n, 2, 2), 0.0, dtype=torch.float64) + 0.03**2 * torch.eye(2, dtype=torch.float64)
    x0 = torch.zeros(n, 4, dtype=torch.float64)
    x0[:, :2] = torch.from_numpy(z[:, 0])
    p0 = torch.diag(torch.tensor([0.03**2, 0.03**2, 0.6**2, 0.6**2], dtype=torch.float64)).expand(n, 4, 4)
    xm, pm = x0[:, None].repeat(1, k, 1), p0[:, None].repeat(1, k, 1, 1)
    mu = kalman.stationary(tpm).expand(n, k).clone()
    xc, pc = x0.clone(), p0.clone()
    err_imm, err_cv, nees_imm, nees_cv, mus = [], [], [], [], []
    for t in range(1, steps):
        zt = torch.from_numpy(z[:, t])
        xm, pm, mu, _, _ = kalman.imm_predict(xm, pm, mu, f, q, tpm)
        xm, pm, mu, x, p = kalman.imm_update(xm, pm, mu, zt, r)
        xc, pc = kalman.predict(xc, pc, f[0], quiet_q)
        xc, pc = kalman.update(xc, pc, zt, r)
        v = torch.from_numpy(vel[:, t])
        for est, cov, err, nees in ((x, p, err_imm, nees_imm), (xc, pc, err_cv, nees_cv)):
            e = est[:, 2:] - v
            err.append((e**2).sum(-1).mean().item())
            nees.append(kalman.mahalanobis2(e, cov[:, 2:, 2:]).mean().item())
        mus.append(mu.mean(0).numpy())
    return err_imm, err_cv, nees_imm, nees_cv, np.array(mus)


def test_imm_follows_a_turn_with_an_honest_velocity_covariance():
    # Independent truth: the scripted walker. A quiet constant-velocity filter alone lags through the turn and
    # is overconfident there; the IMM switches to the manoeuvre model in the turn and back on the straight.
    z, vel = _walk_and_turn(0)
    f, q, tpm = _models(quiet=0.2, manoeuvre=2.5, p_enter=0.02, p_leave=0.1)
    err_imm, err_cv, nees_imm, nees_cv, mus = _run_imm(z, vel, f, q, tpm, q[0])
    turn = slice(31, 45)  # the turn and the first steps after it (t - 1 indexes the lists)
    rmse_imm, rmse_cv = np.sqrt(np.mean(err_imm[turn])), np.sqrt(np.mean(err_cv[turn]))
    assert rmse_imm < 0.6 * rmse_cv, (rmse_imm, rmse_cv)
    assert np.mean(nees_cv[turn]) > 10.0  # the quiet filter alone is overconfident in the turn
    assert 0.5 < np.mean(nees_imm[turn]) < 6.0, np.mean(nees_imm[turn])
    man = mus[:, 1]
    assert max(man[turn]) > 0.5 and np.mean(man[15:29]) < 0.2 and man[-1] < 0.2, (max(man[turn]), man[-1])


def test_turn_model_takes_over_in_a_sharp_turn():
    # A 180 deg turn at 180 deg/s (counter-clockwise): the +omega turn model's probability rises in the turn
    # (above the manoeuvre model's and far above the -omega model's) and falls on the straight parts; the
    # velocity error in the turn is below the two-model IMM's.
    z, vel = _walk_and_turn(1, n=100, rate_deg=180.0, turn_steps=10)
    f, q, tpm = _models(turn_rate=180.0, quiet=0.3, manoeuvre=2.5, p_enter=0.02, p_leave=0.1, t_enter=0.01, t_leave=0.1)
    err4, _, nees4, _, mus = _run_imm(z, vel, f, q, tpm, q[0])
    f2, q2, tpm2 = _models(quiet=0.3, manoeuvre=2.5, p_enter=0.02, p_leave=0.1)
    err2, _, nees2, _, _ = _run_imm(z, vel, f2, q2, tpm2, q2[0])
    turn = slice(31, 40)  # inside the turn (t - 1 indexes the lists)
    left, right = mus[:, 2], mus[:, 3]
    assert max(left[turn]) > 0.6, max(left[turn])
    assert np.mean(left[turn]) > np.mean(mus[turn, 1]) and np.mean(left[turn]) > 5 * np.mean(right[turn])
    assert np.mean(left[15:29]) < 0.1 and left[-1] < 0.1, (np.mean(left[15:29]), left[-1])
    assert np.sqrt(np.mean(err4[turn])) < np.sqrt(np.mean(err2[turn])), (np.mean(err4[turn]), np.mean(err2[turn]))


@pytest.mark.parametrize("models", list(MODEL_SETS))
@pytest.mark.parametrize("seed", [0, 1])
def test_imm_kernels_equal_the_torch_imm(seed, models):
    # The numba tracker's per-track IMM (perception/kernels.py) against kalman.imm_predict / imm_update: the
    # same float64 operations in another order, so equal to rounding: rtol 1e-8 over 30 steps of these random
    # inputs (O(1) covariances updated by measurements of 1-6 cm: the update P - K H P cancels 3-4 digits, and
    # the likelihood ratios carry that on; measured up to 2e-9 of an array's scale with three models; atol 1e-9
    # for the elements near 0).
    kernels = pytest.importorskip("dugmr.perception.kernels")
    if not kernels.AVAILABLE:
        pytest.skip("numba not installed")
    f, q, tpm = _models(**MODEL_SETS[models])
    k = f.shape[0]
    xm, pm, mu, zs, _, has_z = _random_imm_inputs(seed, k=k)
    rv = np.random.default_rng(seed + 7).uniform(1e-4, 4e-3, (zs.shape[0], xm.shape[0]))  # isotropic, as the tracker's
    rs = rv[..., None, None] * np.eye(2)
    ref = _torch_imm(xm, pm, mu, zs, rs, has_z, f, q, tpm)
    chain = torch.cat([tpm, kalman.stationary(tpm)[None]]).numpy()
    fn, qn = f.numpy().copy(), q.numpy().copy()
    x, p = np.zeros((xm.shape[0], 4)), np.zeros((xm.shape[0], 4, 4))
    m4 = kernels._MAX_MODELS
    xs, ps, cv, lv = np.empty((m4, 4)), np.empty((m4, 4, 4)), np.empty(m4), np.empty(m4)
    kg, tmp = np.empty((4, 2)), np.empty((4, 4))
    for t in range(zs.shape[0]):
        for i in range(xm.shape[0]):
            kernels._imm_predict(x[i], p[i], xm[i], pm[i], mu[i], fn, qn, chain, xs, ps, cv, lv, tmp)
            if has_z[t, i]:
                z0, z1 = zs[t, i]
                kernels._imm_update(x[i], p[i], xm[i], pm[i], mu[i], z0, z1, rv[t, i], kg, tmp, lv, xs)
        for got, want in zip((x, p, mu, xm, pm), ref[t], strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-9)
