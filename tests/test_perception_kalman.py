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
    # Optimal gain: the Joseph form equals the standard (I - K H) P.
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
