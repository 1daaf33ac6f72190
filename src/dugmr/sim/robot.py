"""TurtleBot3-class unicycle: action scaling, rate limits and kinematics (paper, Nominal Policy)."""

from __future__ import annotations

import torch

from dugmr.sim.config import RobotConfig
from dugmr.sim.geometry import wrap_angle


def action_to_command(action: torch.Tensor, cfg: RobotConfig) -> torch.Tensor:
    """Map ``a in [-1, 1]^2`` to ``(v, w)``: ``v = v_max (a_v + 1) / 2`` in [0, v_max], ``w = w_max a_w``.

    Out-of-range actions are clipped; a NaN or infinite action raises ``ValueError`` (it would otherwise
    silently become a command).
    """
    if not torch.isfinite(action).all():
        bad = (~torch.isfinite(action)).any(dim=-1).nonzero().flatten().tolist()
        raise ValueError(f"action must be finite, in [-1, 1]^2; got NaN/inf in environment(s) {bad[:8]}")
    a = action.clamp(-1.0, 1.0)
    v = cfg.v_max * (a[..., 0] + 1.0) / 2.0
    w = cfg.w_max * a[..., 1]
    return torch.stack([v, w], dim=-1)


def command_to_action(command: torch.Tensor, cfg: RobotConfig) -> torch.Tensor:
    """Inverse of :func:`action_to_command` (for baselines that compute velocities)."""
    a_v = 2.0 * command[..., 0] / cfg.v_max - 1.0
    a_w = command[..., 1] / cfg.w_max
    return torch.stack([a_v, a_w], dim=-1).clamp(-1.0, 1.0)


def rate_limit(command: torch.Tensor, previous: torch.Tensor, cfg: RobotConfig, dt: float) -> torch.Tensor:
    """Executed command: each component moves towards the request by at most ``acc * dt`` per step."""
    dv = (command[..., 0] - previous[..., 0]).clamp(-cfg.acc_v * dt, cfg.acc_v * dt)
    dw = (command[..., 1] - previous[..., 1]).clamp(-cfg.acc_w * dt, cfg.acc_w * dt)
    return torch.stack([previous[..., 0] + dv, previous[..., 1] + dw], dim=-1)


def integrate(pose: torch.Tensor, command: torch.Tensor, dt: float) -> torch.Tensor:
    """Unicycle step for ``pose`` [B, 3] (x, y, yaw) under constant ``(v, w)`` for ``dt``.

    Exact arc integration: ``x' = x + v/w (sin(yaw + w dt) - sin(yaw))`` etc., falling back to the
    straight-line limit for ``|w| < 1e-6``. Yaw is wrapped to [-pi, pi).
    """
    x, y, yaw = pose.unbind(-1)
    v, w = command.unbind(-1)
    straight = w.abs() < 1e-6
    w_safe = torch.where(straight, torch.ones_like(w), w)
    yaw_new = yaw + w * dt
    x_arc = x + v / w_safe * (torch.sin(yaw_new) - torch.sin(yaw))
    y_arc = y - v / w_safe * (torch.cos(yaw_new) - torch.cos(yaw))
    x_new = torch.where(straight, x + v * dt * torch.cos(yaw), x_arc)
    y_new = torch.where(straight, y + v * dt * torch.sin(yaw), y_arc)
    yaw_new = wrap_angle(yaw_new)
    return torch.stack([x_new, y_new, yaw_new], dim=-1)
