"""Single-environment gymnasium view of :class:`NavEnv` (``gymnasium.make("dugmr/Corridor-v0")``).

Registered when ``dugmr`` is imported; without importing it first, ``gymnasium.make("dugmr:dugmr/Corridor-v0")``
imports and registers in one call. Observations are a ``Dict`` of the sensor keys (``scan`` with ``inf``
for invalid beams, ``odom``, ``local_goal``, ``final_goal``, ``prev_command``); ``info`` carries the
reward terms, the outcome flags and the clearance. Ground truth stays out of both.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

from dugmr.config import from_dict
from dugmr.sim.config import EnvConfig
from dugmr.sim.env import NavEnv

_SENSOR_KEYS = ("scan", "odom", "local_goal", "final_goal", "prev_command")


class GymNavEnv(gym.Env):
    """Gymnasium wrapper over a one-environment ``NavEnv``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: dict[str, Any] | EnvConfig | None = None, render_mode: str | None = None) -> None:
        cfg = config if isinstance(config, EnvConfig) else from_dict(EnvConfig, config or {})
        self.render_mode = render_mode
        self._env = NavEnv(cfg, num_envs=1, seed=0)
        r = cfg.lidar.num_beams
        inf = np.float32(np.inf)
        self.observation_space = gym.spaces.Dict(
            {
                "scan": gym.spaces.Box(0.0, inf, shape=(r,), dtype=np.float32),
                "odom": gym.spaces.Box(-inf, inf, shape=(5,), dtype=np.float32),
                "local_goal": gym.spaces.Box(-inf, inf, shape=(2,), dtype=np.float32),
                "final_goal": gym.spaces.Box(-inf, inf, shape=(2,), dtype=np.float32),
                "prev_command": gym.spaces.Box(-inf, inf, shape=(2,), dtype=np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    @staticmethod
    def _obs(td: TensorDict) -> dict[str, np.ndarray]:
        return {k: td.get(k)[0].numpy().astype(np.float32) for k in _SENSOR_KEYS}

    @staticmethod
    def _info(td: TensorDict) -> dict[str, Any]:
        info: dict[str, Any] = {k: bool(td.get(k)[0, 0]) for k in ("success", "collision", "timeout")}
        info["clearance"] = float(td.get("clearance")[0, 0])
        info["reward_terms"] = {k: float(v[0, 0]) for k, v in td.get("reward_terms").items()}
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):  # type: ignore[override]
        super().reset(seed=seed)
        if seed is not None:
            self._env.set_seed(seed)
        td = TensorDict({}, batch_size=[1])
        if options and "task_id" in options:
            td.set("task_id", torch.tensor([int(options["task_id"])]))
        out = self._env.reset(td)
        info = {"clearance": float(out.get("clearance")[0, 0])}
        return self._obs(out), info

    def step(self, action: np.ndarray):  # type: ignore[override]
        a = torch.as_tensor(np.asarray(action, dtype=np.float32)).reshape(1, 2)
        out = self._env.step(TensorDict({"action": a}, batch_size=[1])).get("next")
        return (
            self._obs(out),
            float(out.get("reward")[0, 0]),
            bool(out.get("terminated")[0, 0]),
            bool(out.get("truncated")[0, 0]),
            self._info(out),
        )

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        if self.render_mode != "rgb_array":
            return None
        return self._env.render(0)


def register_envs() -> None:
    """Register ``dugmr/Corridor-v0`` (procedural training corridors) once."""
    if "dugmr/Corridor-v0" not in gym.registry:
        gym.register(id="dugmr/Corridor-v0", entry_point="dugmr.sim.gym:GymNavEnv")
