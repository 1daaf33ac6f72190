"""Reward terms of the paper, one named function per term (shapes [B]).

The nominal reward is their sum (Eq. nominal-total-reward); the env writes each term under
``("reward_terms", <name>)`` so stages log them as ``reward/<name>``. Constants come from
:class:`dugmr.sim.config.RewardConfig`.
"""

from __future__ import annotations

import torch

from dugmr.sim.config import RewardConfig

NOMINAL_TERMS = ("progress", "goal", "collision", "timeout", "near", "close", "reg")


def progress(d_before: torch.Tensor, d_after: torch.Tensor, cfg: RewardConfig) -> torch.Tensor:
    """Eq. nominal-progress-reward: ``4.0 (d_t - d_{t+1})``, distances to the same (pre-step) local goal."""
    return cfg.progress * (d_before - d_after)


def goal(success: torch.Tensor, cfg: RewardConfig) -> torch.Tensor:
    """Eq. nominal-terminal-rewards: ``+60`` when the step ends within the goal tolerance."""
    return cfg.goal * success.float()


def collision(collided: torch.Tensor, cfg: RewardConfig) -> torch.Tensor:
    """Eq. nominal-terminal-rewards: ``-100`` on collision."""
    return cfg.collision * collided.float()


def timeout(timed_out: torch.Tensor, cfg: RewardConfig) -> torch.Tensor:
    """Eq. nominal-terminal-rewards: ``-40`` on timeout."""
    return cfg.timeout * timed_out.float()


def near(clearance_after: torch.Tensor, cfg: RewardConfig) -> torch.Tensor:
    """Eq. nominal-near-reward: ``-0.125 clip((1.2 - c_{t+1}) / (1.2 - 0.101), 0, 1)``."""
    phi = ((cfg.near_range - clearance_after) / (cfg.near_range - cfg.near_anchor)).clamp(0.0, 1.0)
    return cfg.near * phi


def close(clearance_before: torch.Tensor, clearance_after: torch.Tensor, dt: float, cfg: RewardConfig) -> torch.Tensor:
    """Eq. nominal-close-reward: ``-0.1 clip(max(0, c_t - c_{t+1}) / (0.22 dt), 0, 1)``."""
    decrease = (clearance_before - clearance_after).clamp(min=0.0)
    return cfg.close * (decrease / (cfg.close_speed * dt)).clamp(0.0, 1.0)


def regularization(command: torch.Tensor, previous: torch.Tensor, dt: float, cfg: RewardConfig) -> torch.Tensor:
    """Eq. nominal-regularization on executed commands ``(v_t, w_t)`` and ``(v_{t-1}, w_{t-1})``:
    ``-0.04 - 0.1 max(|w| - 1.2, 0) - 0.02 [v <= 0.05] - 0.05 |dv| / (0.60 dt) - 0.05 |dw| / (7.50 dt)``.
    """
    v, w = command[..., 0], command[..., 1]
    dv = (v - previous[..., 0]).abs()
    dw = (w - previous[..., 1]).abs()
    return (
        cfg.reg_const
        + cfg.reg_turn * (w.abs() - cfg.reg_turn_free).clamp(min=0.0)
        + cfg.reg_slow * (v <= cfg.reg_slow_speed).float()
        + cfg.reg_dv * dv / (cfg.reg_dv_scale * dt)
        + cfg.reg_dw * dw / (cfg.reg_dw_scale * dt)
    )
