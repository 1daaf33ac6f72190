"""dugmr: uncertainty-aware dynamic grid mapping and risk-triggered recovery for local navigation."""

from __future__ import annotations

import os

# Idle OpenMP workers (torch's intra-op pool) sleep instead of spinning against other processes' cores; read
# when torch loads libgomp, so only effective where dugmr is imported before torch (see dugmr/threads.py).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("KMP_BLOCKTIME", "0")

from dugmr import _numba  # noqa: F401 - numba's threading layer must be chosen before any kernel runs
from dugmr.envs import make_env
from dugmr.sim.config import EnvConfig
from dugmr.sim.gym import register_envs

__version__ = "0.1.0"
__all__ = ["EnvConfig", "make_env", "__version__"]

register_envs()
