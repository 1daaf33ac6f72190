"""``make_env``: the one entry point that builds a batched TorchRL navigation env from names or configs."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from dugmr.sim.config import EnvConfig, from_dict
from dugmr.sim.env import NavEnv

OBSERVATIONS = ("none",)  # observation transforms register here as they land (see docs/observations.md)


def make_env(
    num_envs: int = 1,
    observation: str = "none",
    device: str | torch.device = "cpu",
    seed: int | None = 0,
    config: EnvConfig | Mapping[str, Any] | None = None,
    **overrides: Any,
) -> NavEnv:
    """A batch-locked TorchRL env with ``batch_size=[num_envs]``.

    Args:
        num_envs: number of environments simulated together.
        observation: observation representation; ``"none"`` gives the raw sensor keys (scan, odometry,
            local goal, previous command).
        device: torch device of the env's tensors.
        seed: seed of the env's generator (same seed, same rollout).
        config: an :class:`EnvConfig` or a mapping (e.g. a Hydra ``env`` node).
        **overrides: top-level :class:`EnvConfig` fields, e.g. ``max_steps=300``, ``world_file=...``.
    """
    if observation not in OBSERVATIONS:
        raise ValueError(f"observation={observation!r} is not available; choose one of {list(OBSERVATIONS)}")
    if isinstance(config, EnvConfig):
        if overrides:
            data = {**_to_dict(config), **overrides}
            config = from_dict(EnvConfig, data)
    else:
        config = from_dict(EnvConfig, {**dict(config or {}), **overrides})
    return NavEnv(config, num_envs=num_envs, device=device, seed=seed)


def _to_dict(cfg: EnvConfig) -> dict[str, Any]:
    import dataclasses

    return dataclasses.asdict(cfg)
