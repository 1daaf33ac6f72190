"""Controllers from config nodes: ``make_controller(cfg.controller, env)``.

A node (``conf/controller/<name>.yaml``) holds ``name``, ``_target_`` (the controller class, dotted path) and
the class's parameter fields; :func:`make_controller` imports ``_target_`` and calls its ``from_config`` with
the other fields. ``CONTROLLERS`` names the classical controllers this module knows.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from dugmr.config import ConfigError
from dugmr.control.base import Controller

#: controller name -> class path (the ``_target_`` of ``conf/controller/<name>.yaml``)
CONTROLLERS: dict[str, str] = {
    "stop": "dugmr.control.base.StopController",
    "dwa": "dugmr.control.dwa.DWAController",
    "mppi": "dugmr.control.mppi.MPPIController",
    "orca": "dugmr.control.orca.ORCAController",
}


def resolve(target: str) -> type:
    """The class named by a dotted ``_target_`` path."""
    module, _, attr = str(target).rpartition(".")
    if not module:
        raise ConfigError(f"controller _target_={target!r} must be a dotted path, e.g. dugmr.control.dwa.DWAController")
    try:
        cls = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"controller _target_={target!r} cannot be imported: {e}") from e
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise ConfigError(f"controller _target_={target!r} is not a Controller subclass")
    return cls


def make_controller(node: Mapping[str, Any], env: Any = None) -> Controller:
    """Build the controller of a config node: ``_target_`` (or a known ``name``) plus its parameter fields."""
    params = {str(k): v for k, v in dict(node).items()}
    name = params.pop("name", None)
    target = params.pop("_target_", None)
    if target is None:
        if name not in CONTROLLERS:
            raise ConfigError(f"controller node needs _target_ or a name in {sorted(CONTROLLERS)}; got name={name!r}")
        target = CONTROLLERS[name]
    cls = resolve(target)
    return cls.from_config(_plain(params), env)  # type: ignore[attr-defined]  # a Controller subclass


def _plain(value: Any) -> Any:
    """OmegaConf containers -> plain dicts/lists (so from_dict sees ordinary types)."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(value, (DictConfig, ListConfig)):
            return OmegaConf.to_container(value, resolve=True)
    except ImportError:  # pragma: no cover - hydra is a dependency
        pass
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value
