"""Constant-velocity Kalman filter on the state (x, y, vx, vy), batched over any leading dimensions.

Model (Bar-Shalom, Li and Kirubarajan 2001, sec. 6.3.3, discrete white noise acceleration)::

    x_{t+dt} = F x_t + w,   F = [[I, dt I], [0, I]],   w ~ N(0, Q),
    Q = accel_std^2 [[dt^4/4 I, dt^3/2 I], [dt^3/2 I, dt^2 I]]
    z_t = H x_t + v,        H = [I, 0],                v ~ N(0, R)

The update uses the Joseph form ``P = (I - K H) P (I - K H)^T + K R K^T``, which stays symmetric positive
definite in float32 as well; the tracker keeps its state in float64 regardless.
"""

from __future__ import annotations

import torch


def transition(dt: float, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> torch.Tensor:
    """State transition ``F`` [4, 4] of the constant-velocity model."""
    f = torch.eye(4, dtype=dtype, device=device)
    f[0, 2] = f[1, 3] = dt
    return f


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
        Posterior means [..., 4] and covariances [..., 4, 4] (Joseph form).
    """
    y, s = innovation(x, p, z, r)
    k = p[..., :, :2] @ inv2(s)  # [..., 4, 2] = P H^T S^-1
    x = x + (k @ y[..., None])[..., 0]
    eye = torch.eye(4, dtype=x.dtype, device=x.device)
    a = eye.expand_as(p).clone()
    a[..., :, :2] -= k  # I - K H
    p = a @ p @ a.transpose(-1, -2) + k @ r @ k.transpose(-1, -2)
    return x, p
