"""dugmr: uncertainty-aware dynamic grid mapping and risk-triggered recovery for local navigation."""

from __future__ import annotations

from dugmr import _numba  # noqa: F401 - numba's threading layer must be chosen before any kernel runs
from dugmr.envs import make_env
from dugmr.sim.config import EnvConfig
from dugmr.sim.gym import register_envs

__version__ = "0.1.0"
__all__ = ["EnvConfig", "make_env", "__version__"]

register_envs()
