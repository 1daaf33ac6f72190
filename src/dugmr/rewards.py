"""Reward terms of the paper, one named function per term (shapes [B]).

The nominal reward is their sum (Eq. nominal-total-reward); the env writes each term under
``("reward_terms", <name>)`` so stages log them as ``reward/<name>``. The constants of both rewards live
here: :class:`RewardConfig` (nominal, the ``env.reward`` node) and :class:`RecoveryRewardConfig` (recovery,
``stage.reward``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

from dugmr.config import ConfigError, check_range

NOMINAL_TERMS = ("progress", "goal", "collision", "timeout", "near", "close", "reg")


@dataclass
class RewardConfig:
    """Nominal reward constants (paper Eqs. nominal-progress-reward ... nominal-regularization)."""

    progress: float = 4.0
    goal: float = 60.0
    collision: float = -100.0
    timeout: float = -40.0
    near: float = -0.125
    near_range: float = 1.2  # m
    near_anchor: float = 0.101  # m, reward-shaping anchor (0.19 - 0.089)
    close: float = -0.1
    close_speed: float = 0.22  # m/s, normaliser of the clearance decrease per step
    reg_const: float = -0.04
    reg_turn: float = -0.1
    reg_turn_free: float = 1.2  # rad/s
    reg_slow: float = -0.02
    reg_slow_speed: float = 0.05  # m/s
    reg_dv: float = -0.05
    reg_dv_scale: float = 0.60  # m/s^2
    reg_dw: float = -0.05
    reg_dw_scale: float = 7.50  # rad/s^2

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ConfigError(f"reward.{f.name}={v!r} must be finite")
        for name in ("near_range", "close_speed", "reg_dv_scale", "reg_dw_scale"):
            check_range(f"reward.{name}", getattr(self, name), 0.0, 1e6, lo_open=True)
        if self.near_range <= self.near_anchor:
            raise ConfigError("reward.near_range must exceed reward.near_anchor")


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


# --- recovery reward (paper, Eq. recovery-total-reward) --------------------------------------------------

RECOVERY_TERMS = ("risk", "goal", "collision", "timeout", "handoff", "clearance", "forward", "reg")


@dataclass
class RecoveryRewardConfig:
    """Recovery reward constants (paper Eqs. recovery-risk-reward ... recovery-regularization)."""

    alpha: float = 1.0  # risk-reduction weight
    goal: float = 8.0  # final success
    collision: float = -12.0  # final collision
    timeout: float = -4.0  # final timeout
    handoff: float = -4.0  # the nominal continuation after a handoff ends in collision or timeout
    clearance: float = -0.25
    clearance_range: float = 0.35  # m
    forward: float = -0.20
    forward_range: float = 0.35  # m
    reg_const: float = -0.01
    reg_action: float = -0.005
    reg_change: float = -0.01

    def validate(self, prefix: str = "stage.reward.") -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ConfigError(f"{prefix}{f.name}={v!r} must be finite")
        for name in ("clearance_range", "forward_range"):
            check_range(f"{prefix}{name}", getattr(self, name), 0.0, 10.0, lo_open=True)
        check_range(f"{prefix}alpha", self.alpha, 0.0, 1e3)


def recovery_risk(score_before: torch.Tensor, score_after: torch.Tensor, cfg: RecoveryRewardConfig) -> torch.Tensor:
    """Eq. recovery-risk-reward: ``alpha (r_t - r_{t+1})``, RVF scores before and after the step."""
    return cfg.alpha * (score_before - score_after)


def recovery_terminal(
    success: torch.Tensor, collided: torch.Tensor, timed_out: torch.Tensor, cfg: RecoveryRewardConfig
) -> dict[str, torch.Tensor]:
    """Eq. recovery-terminal-reward: ``+8`` final success, ``-12`` final collision, ``-4`` final timeout."""
    return {
        "goal": cfg.goal * success.float(),
        "collision": cfg.collision * collided.float(),
        "timeout": cfg.timeout * timed_out.float(),
    }


def recovery_handoff(failed: torch.Tensor, cfg: RecoveryRewardConfig) -> torch.Tensor:
    """Eq. recovery-handoff-reward: ``-4`` when the nominal execution after a handoff ends in collision or timeout."""
    return cfg.handoff * failed.float()


def recovery_clearance(clearance_after: torch.Tensor, cfg: RecoveryRewardConfig) -> torch.Tensor:
    """Eq. recovery-clearance-reward: ``-0.25 (max(0, 0.35 - k_{t+1}) / 0.35)^2``."""
    short = (cfg.clearance_range - clearance_after).clamp(min=0.0) / cfg.clearance_range
    return cfg.clearance * short.square()


def recovery_forward(clearance_after: torch.Tensor, v: torch.Tensor, cfg: RecoveryRewardConfig) -> torch.Tensor:
    """Eq. recovery-forward-reward: ``-0.20 [k_{t+1} < 0.35 and v_t > 0] v_t``."""
    close = (clearance_after < cfg.forward_range) & (v > 0)
    return cfg.forward * close.float() * v


def recovery_regularization(action: torch.Tensor, previous: torch.Tensor, cfg: RecoveryRewardConfig) -> torch.Tensor:
    """Eq. recovery-regularization on normalized actions: ``-0.01 - 0.005 |a_t|^2 - 0.01 |a_t - a_{t-1}|^2``."""
    return (
        cfg.reg_const + cfg.reg_action * action.square().sum(-1) + cfg.reg_change * (action - previous).square().sum(-1)
    )
