"""numba settings shared by every compiled kernel (imported first by ``dugmr/__init__.py``).

numba's default OpenMP threading layer keeps its workers spinning after a parallel kernel; on a 2-core
machine they starve torch's own threads, and the torch ops between kernels ran up to 50x slower (measured:
the DUGM pipeline at B=64 took 117 ms per step with ``omp`` and 18 ms with ``workqueue``). The workqueue
layer's workers sleep between launches. A user's ``NUMBA_THREADING_LAYER`` is respected. The workqueue
layer runs one parallel region at a time: use processes (``MultiSyncCollector``), not threads, to
parallelise environments.
"""

from __future__ import annotations

import os

try:
    import numba

    if "NUMBA_THREADING_LAYER" not in os.environ:
        numba.config.THREADING_LAYER = "workqueue"  # type: ignore[attr-defined]  # set at run time
except ImportError:  # pragma: no cover - numba is optional at run time; the torch paths need nothing
    pass
