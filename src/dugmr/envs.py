"""``make_env``: the one entry point that builds a batched TorchRL navigation env from names or configs."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import torch
from torchrl.envs import Compose, EnvBase, TransformedEnv

from dugmr.config import ConfigError, from_dict
from dugmr.observations import OBSERVATIONS
from dugmr.observations.config import ObservationConfig
from dugmr.perception import Tracker
from dugmr.perception import tracker_config as make_tracker_config
from dugmr.perception.config import ENV_FIELDS
from dugmr.sim.config import EnvConfig
from dugmr.sim.env import NavEnv


def observation_names() -> list[str]:
    """Valid values of ``observation``: ``"none"`` (raw sensor keys) and every registered representation."""
    return ["none", *OBSERVATIONS]


def make_env(
    num_envs: int = 1,
    observation: str = "none",
    device: str | torch.device = "cpu",
    seed: int | None = 0,
    config: EnvConfig | Mapping[str, Any] | None = None,
    observation_config: Any = None,
    tracker_config: Any = None,
    tracks: bool = False,
    **overrides: Any,
) -> EnvBase:
    """A batch-locked TorchRL env with ``batch_size=[num_envs]``.

    Args:
        num_envs: number of environments simulated together.
        observation: ``"none"`` gives the bare :class:`NavEnv` with the raw sensor keys (scan, odometry, local
            goal, previous command); a representation name (``dugm``, ``ddgm``, ``ddgm_fi``, ``ogm``,
            ``ogm_v2``, ``lidar_history``) wraps it in a ``TransformedEnv`` that adds ``("observation", ...)``,
            with the :class:`~dugmr.perception.Tracker` in front when the representation uses tracks.
        device: torch device of the env's tensors.
        seed: seed of the env's generator (same seed, same rollout).
        config: an :class:`EnvConfig` or a mapping (e.g. a Hydra ``env`` node).
        observation_config: an ``ObservationConfig`` or a mapping of its fields (Hydra ``observation``).
        tracker_config: a ``TrackerConfig`` or a mapping (Hydra ``perception``).
        tracks: add the Tracker (``("tracks", ...)``) even when the observation does not need it, e.g. for
            ORCA or DRL-VO on ``observation="none"``.
        **overrides: top-level :class:`EnvConfig` fields, e.g. ``max_steps=300``, ``world_file=...``.
    """
    names = observation_names()
    if observation not in names:
        raise ValueError(f"observation={observation!r} is not available; choose one of {names}")
    if isinstance(config, EnvConfig):
        if overrides:
            config = from_dict(EnvConfig, {**dataclasses.asdict(config), **overrides})
    else:
        config = from_dict(EnvConfig, {**dict(config or {}), **overrides})
    env = NavEnv(config, num_envs=num_envs, device=device, seed=seed)
    transforms = (
        [] if observation == "none" else observation_transforms(observation, config, observation_config, tracker_config)
    )
    if tracks and not any(type(t).__name__ == "Tracker" for t in transforms):
        transforms.insert(0, make_tracker(config, tracker_config))
    if not transforms:
        return env
    return TransformedEnv(env, Compose(*transforms))


def make_tracker(env_cfg: EnvConfig, tracker_config: Any = None) -> Any:
    """A :class:`~dugmr.perception.Tracker` matched to the env's LiDAR and control step.

    ``num_beams``, ``range_max`` and ``dt`` (``perception.config.ENV_FIELDS``) are the env's; a mapping that
    sets one of them (a run config saved before they left ``conf/perception/``) must agree with the env.
    """
    from_env = {"num_beams": env_cfg.lidar.num_beams, "range_max": env_cfg.lidar.range_max, "dt": env_cfg.dt}
    if isinstance(tracker_config, Mapping):
        where = {"num_beams": "env.lidar.num_beams", "range_max": "env.lidar.range_max", "dt": "env.dt"}
        for k in ENV_FIELDS:
            if k in tracker_config and tracker_config[k] != from_env[k]:
                raise ConfigError(
                    f"perception.{k}={tracker_config[k]!r} differs from {where[k]}={from_env[k]!r}: the tracker "
                    f"takes it from the env; drop perception.{k}"
                )
    return Tracker(make_tracker_config(tracker_config, **from_env))


def observation_transforms(
    observation: str, env_cfg: EnvConfig, observation_config: Any = None, tracker_config: Any = None
) -> list:
    """The transforms that turn sensor keys into ``observation`` (tracker first when needed)."""
    cls = OBSERVATIONS[observation]
    if isinstance(observation_config, ObservationConfig):
        ocfg = observation_config
        if ocfg.name != observation:
            raise ValueError(f"observation_config.name={ocfg.name!r} does not match observation={observation!r}")
    else:
        ocfg = from_dict(ObservationConfig, {**dict(observation_config or {}), "name": observation})
    transforms: list = []
    if cls.needs_tracks:
        transforms.append(make_tracker(env_cfg, tracker_config))
    transforms.append(cls(ocfg, env_cfg))
    return transforms
