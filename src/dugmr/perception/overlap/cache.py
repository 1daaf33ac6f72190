"""numba's on-disk cache for the overlap kernels, invalidated by the source files they compile in.

numba stamps a cached function with its own source file only. The overlap kernels compile in
:func:`dugmr.perception.kernels._step_env` (with :func:`dugmr.perception.clustering.split_marks`) and the
intrinsics of :mod:`dugmr._atomics` and :mod:`.syscalls`, so after an edit there a plain ``cache=True``
would keep loading the old machine code.
:class:`DependentLocator` stamps the functions of this subpackage with their file and :data:`DEPENDENCIES`
together. It wraps numba's own locators (the cache stays where numba would put it) through numba's locator
list, which is not public API: where that list is missing, :data:`CACHE` is False and the kernels are
compiled afresh in each process instead (a few seconds when the overlap is first attached).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

_HERE = Path(__file__).resolve().parent
_DUGMR = _HERE.parents[1]
DEPENDENCIES = (
    _DUGMR / "perception" / "kernels.py", _DUGMR / "perception" / "clustering.py", _DUGMR / "_atomics.py",
    _HERE / "syscalls.py",
)


def stamp(paths: tuple[Path, ...] = DEPENDENCIES) -> str:
    """SHA-256 over the contents of ``paths`` (in order): changes when any of them does."""
    h = hashlib.sha256()
    for p in paths:
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


try:
    from numba.core import caching

    _impl: Any = getattr(caching, "CacheImpl", None) or caching._CacheImpl  # type: ignore[attr-defined]  # older name
    _LOCATORS: list[Any] | None = _impl._locator_classes
    _Base: Any = caching._CacheLocator
except (ImportError, AttributeError):  # pragma: no cover - another numba layout: no cache
    _LOCATORS, _Base = None, object


class DependentLocator(_Base):  # type: ignore[misc, valid-type]
    """numba's locator for a function of this subpackage, with :func:`stamp` added to its source stamp."""

    def __init__(self, inner: Any):
        self._inner = inner
        self._py_file = getattr(inner, "_py_file", "")  # numba names it in its cannot-cache warning

    def ensure_cache_path(self) -> None:
        self._inner.ensure_cache_path()

    def get_cache_path(self) -> str:
        return str(self._inner.get_cache_path())

    def get_source_stamp(self) -> Any:
        return (self._inner.get_source_stamp(), stamp())

    def get_disambiguator(self) -> str:
        return str(self._inner.get_disambiguator())

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> DependentLocator | None:
        if _LOCATORS is None or Path(py_file).resolve().parent != _HERE:
            return None  # any other function: numba's locators as usual
        for other in _LOCATORS:
            if other is not cls:
                inner = other.from_function(py_func, py_file)
                if inner is not None:
                    return cls(inner)
        return None


if _LOCATORS is not None and DependentLocator not in _LOCATORS:
    _LOCATORS.insert(0, DependentLocator)
CACHE = _LOCATORS is not None
