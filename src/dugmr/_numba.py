"""numba settings shared by every compiled kernel (imported first by ``dugmr/__init__.py``).

Threading layer: OpenMP first. Measured on the 2-vCPU development machine (2026-12-16): launching a
parallel kernel costs ~2 us with ``omp`` and ~100-135 us with ``workqueue``, whose workers sleep between
launches and must be woken; a parallel kernel followed by a 2-thread torch op took the sum of the two with
``omp`` (5.9 ms) and 1.6x the sum with ``workqueue`` (10.4 ms). numba's OpenMP pool (the system libgomp) is
not torch's (its bundled libgomp). An earlier version of this package measured the opposite (the DUGM
pipeline 117 ms per step with ``omp`` against 18 ms with ``workqueue``); its kernels and call pattern have
changed since and the cause was not isolated, so ``scripts/bench_env.py`` prints the layer in use and the
choice can be checked on any machine (``NUMBA_THREADING_LAYER=workqueue python scripts/bench_env.py``).
Where OpenMP is missing numba falls back to TBB, then workqueue. A user's ``NUMBA_THREADING_LAYER`` is
respected.
"""

from __future__ import annotations

import os
from typing import Any

try:
    import numba

    if "NUMBA_THREADING_LAYER" not in os.environ:
        numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]  # type: ignore[attr-defined]
        numba.config.THREADING_LAYER = "default"  # type: ignore[attr-defined]  # the first of the priority list
except ImportError:  # pragma: no cover - numba is optional at run time; the torch paths need nothing
    pass


def parallel_chunks(batch: int) -> int:
    """Threads to split a batch of ``batch`` environments over (0: run serially).

    Parallel when numba has several threads and every thread gets at least two environments: below that a
    launch costs more than it saves.
    """
    try:
        threads = numba.get_num_threads()
    except NameError:  # pragma: no cover - numba missing
        return 0
    return threads if threads > 1 and batch >= 2 * threads else 0


def run_chunked(serial: Any, parallel: Any, batch: int, *args: Any) -> None:
    """Run a ``kernel(first, stride, *args)`` over the batch: ``parallel(chunks, *args)`` (one interleaved
    slice per thread) where :func:`parallel_chunks` says so, else ``serial(0, 1, *args)``."""
    chunks = parallel_chunks(batch)
    if chunks:
        parallel(chunks, *args)
    else:
        serial(0, 1, *args)
