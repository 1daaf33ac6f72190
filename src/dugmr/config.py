"""The configuration toolkit of the whole project: the error type, range checks and dataclass building.

Every typed config (the simulator's ``dugmr.sim.config``, the rewards, the observations, the tracker, the
models, the controllers) is a dataclass with a ``validate`` method that uses :func:`check_range` and
:func:`check_interval`; :func:`from_dict` builds one from a plain mapping (e.g. a Hydra node), rejecting
unknown fields and out-of-range values with a message that names the field and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from dugmr.errors import DugmrUserError

T = TypeVar("T")


class ConfigError(DugmrUserError, ValueError):
    """A configuration value is missing, unknown or out of its allowed range."""


def check_range(name: str, value: float, lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False) -> None:
    """Raise :class:`ConfigError` naming ``name`` when ``value`` is outside ``[lo, hi]`` (``(`` / ``)`` for an
    open end)."""
    bad = (
        not math.isfinite(value) or (value >= hi if hi_open else value > hi) or (value <= lo if lo_open else value < lo)
    )
    if bad:
        left, right = "(" if lo_open else "[", ")" if hi_open else "]"
        raise ConfigError(f"{name}={value!r} is outside the allowed range {left}{lo}, {hi}{right}")


def check_interval(name: str, pair: tuple[float, float] | list[float], lo: float, hi: float) -> None:
    """Check a ``[low, high]`` sampling interval: two values inside ``[lo, hi]`` with low <= high."""
    if len(pair) != 2:
        raise ConfigError(f"{name} must be a [low, high] pair, got {pair!r}")
    check_range(f"{name}[0]", float(pair[0]), lo, hi)
    check_range(f"{name}[1]", float(pair[1]), lo, hi)
    if pair[0] > pair[1]:
        raise ConfigError(f"{name}={list(pair)!r}: low must not exceed high")


def from_dict(cls: type[T], data: Mapping[str, Any] | None, prefix: str = "") -> T:
    """Build dataclass ``cls`` from a mapping, recursing into nested dataclasses.

    Unknown keys raise :class:`ConfigError` naming the key (with ``prefix``, e.g. ``stage.ppo.lrr``) and the
    allowed ones, so a typo in a Hydra override never silently falls back to a default. Lists become tuples
    where the field is a tuple. A value is checked against the type of the field's default, or, where the
    field is annotated as a union (``float | None``, ``str | float``), against each member in turn.
    """
    data = dict(data or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = prefix.rstrip(".") or cls.__name__
        raise ConfigError(f"unknown field(s) {[f'{prefix}{k}' for k in unknown]} in {where}; allowed: {sorted(fields)}")
    hints = _type_hints(cls)
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        f = fields[name]
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        where = f"{prefix}{name}"
        if dataclasses.is_dataclass(default) and not isinstance(default, type):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{where} must be a mapping of its fields, got {value!r}")
            kwargs[name] = from_dict(type(default), value, prefix=f"{where}.")
        else:
            kwargs[name] = _check_union(where, value, default, hints.get(name))
    return cls(**kwargs)


def _type_hints(cls: type) -> dict[str, Any]:
    """The evaluated field annotations of ``cls``; {} where one names a type only imported for type checking."""
    try:
        return typing.get_type_hints(cls)
    except (NameError, TypeError):
        return {}


# A value of each type a union member may name, for :func:`_check_type` (which reads the type off a default).
_SAMPLES: dict[Any, Any] = {bool: False, int: 0, float: 0.0, str: "", tuple: ()}
_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a string", tuple: "a list"}


def _check_union(where: str, value: Any, default: Any, hint: Any) -> Any:
    """``value`` checked against the members of a union annotation ``hint``, else against ``default``'s type."""
    if typing.get_origin(hint) not in (typing.Union, types.UnionType):
        return _check_type(where, value, default)
    kinds = [typing.get_origin(m) or m for m in typing.get_args(hint)]
    if any(k is not type(None) and k not in _SAMPLES for k in kinds):
        return value  # a member this toolkit has no check for (e.g. a Literal): the dataclass checks it
    if value is None and type(None) in kinds:
        return None
    if value is not None:
        for k in kinds:
            if k is not type(None):
                try:
                    return _check_type(where, value, _SAMPLES[k])
                except ConfigError:
                    continue
    names = [_NAMES.get(k, "null") for k in kinds]
    raise ConfigError(f"{where} must be {' or '.join(names)}, got {value!r}")


def _check_type(where: str, value: Any, default: Any) -> Any:
    """``value`` converted to the type of ``default``, or :class:`ConfigError` naming the field."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return int(value)
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        return float(value)
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}")
        if default and all(isinstance(d, (int, float)) and not isinstance(d, bool) for d in default):
            if len(default) == 2 and len(value) != 2:  # [low, high] intervals and (rows, cols) pairs
                raise ConfigError(f"{where} must have 2 entries, got {list(value)!r}")
            return tuple(_check_type(f"{where}[{i}]", v, default[0]) for i, v in enumerate(value))
        return tuple(value)
    if isinstance(default, str) or default is None:
        if value is not None and not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    return value
