"""dugmr: uncertainty-aware dynamic grid mapping and risk-triggered recovery for local navigation."""

from __future__ import annotations

from dugmr.envs import make_env
from dugmr.sim.config import EnvConfig
from dugmr.sim.gym import register_envs

__version__ = "0.1.0"
__all__ = ["EnvConfig", "make_env", "__version__"]

register_envs()
