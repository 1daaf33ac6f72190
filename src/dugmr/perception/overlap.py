"""Tracking each environment's scan on a second core while the simulator ray-casts the next ones.

With serial kernels (numba's default ``workqueue`` layer, see :mod:`dugmr._numba`) a batched step runs on
one core: pedestrians, robot, ray casting, then the tracker. :class:`TrackerOverlap` moves the tracker
onto a helper thread and into the same step: the simulator ray-casts and noises environment ``b``, stores
``b + 1`` into a progress counter (:func:`dugmr.sim.kernels.scan_publish`), and goes on with ``b + 1``
while the helper runs :func:`~dugmr.perception.kernels._step_env` on ``b``. When the ray casting is done
the main thread claims the environments the helper has not reached (each one is claimed once, through an
atomic counter), then waits for the helper's last one. Environments are independent, so the state and the
outputs are the serial kernel's, bit for bit, whichever thread ran each environment (tested).

The helper is a daemon thread inside one ``nogil`` numba function for the life of the object: it never
takes the GIL. Between steps it naps on futex timeouts until shortly before the next step is due (from the
shortest recent step period) and then spins, so the main thread opens a step with a few atomic stores and
no wake-up. If the helper is not scheduled (another process holds the second core) the main thread tracks
the environments it has not reached; if it keeps holding the joins up, the overlap backs off to the serial
tracker for a while (:meth:`TrackerOverlap._contention`; what counts as a late join is the injectable
:attr:`TrackerOverlap.is_late`, so that tests neither depend on nor are disturbed by the machine's load).

:class:`~dugmr.perception.transform.Tracker` attaches one to a :class:`~dugmr.sim.env.NavEnv` that reads
its scan directly (``TrackerConfig.overlap``); nothing else needs to know about it.
"""

from __future__ import annotations

import os
import threading
import time
import weakref
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from dugmr._numba import parallel_chunks
from dugmr.perception import kernels
from dugmr.perception.kernels import _CANCEL, _CTL_SIZE, _PROGRESS
from dugmr.perception.kernels import OVERLAP_AVAILABLE as AVAILABLE

if TYPE_CHECKING:
    from dugmr.perception.transform import TrackerCore

# Contention back-off (TrackerOverlap._contention): a join that waits longer than this for the helper is late.
_LATE_S, _BACKOFF_MIN, _BACKOFF_MAX = 300e-6, 64, 4096


def late_by_the_clock(waited: float) -> bool:
    """The default contention signal (:attr:`TrackerOverlap.is_late`): a join that waited more than ``_LATE_S``."""
    return waited > _LATE_S


if AVAILABLE:
    from dugmr.perception.kernels import _cancel, _drain, _helper_loop, _post, _stop, _wait_done


def usable(core: TrackerCore, batch: int) -> str | None:
    """Why ``core`` cannot overlap with the simulator at this batch size (None when it can)."""
    if not AVAILABLE:
        return "needs numba and Linux x86-64 (futex)"
    if not core.use_numba:
        return "needs the numba tracker backend"
    if not core.cfg.overlap:
        return "TrackerConfig.overlap is False"
    if batch < 2:
        return "needs at least 2 environments"
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cpus = os.cpu_count() or 1
    import numba

    if cpus < 2 or numba.get_num_threads() < 2:
        return "needs 2 CPUs and 2 numba threads (NUMBA_NUM_THREADS)"
    if parallel_chunks(batch):
        return "the kernels already split the batch over threads (OpenMP layer)"
    import multiprocessing

    if multiprocessing.parent_process() is not None:
        return "in a child process (e.g. a multi-process collector's worker: the workers share the cores)"
    return None


class TrackerOverlap:
    """A helper thread that steps ``core`` (a :class:`~dugmr.perception.transform.TrackerCore`) on the
    scan rows that the simulator publishes.

    The simulator side (:meth:`dugmr.sim.env.NavEnv.attach_scan_consumer`) calls :meth:`begin` just before
    its ray casting, writes the poses into :attr:`pose`, ray-casts into :attr:`scan` through :attr:`ctl`,
    and calls :meth:`end` with the scan tensor it returns (in a ``finally``: a step that raised cancels the
    rows it did not publish). The tracker then takes the result with :meth:`collect`.

    Args:
        core: the tracker (its state is created for ``batch`` environments if it is missing).
        batch: B.
        is_late: the contention signal of the back-off (:meth:`_contention`; the attribute :attr:`is_late`):
            called once per closed step with the seconds the join waited for the helper (``time.perf_counter``),
            True marks the join late. The default, :func:`late_by_the_clock`, is the production rule; tests
            pin it (``lambda waited: False``: never backs off, whatever the machine's load) or script it.
    """

    def __init__(self, core: TrackerCore, batch: int, is_late: Callable[[float], bool] = late_by_the_clock):
        reason = usable(core, batch)
        if reason is not None:
            raise RuntimeError(f"tracker overlap unavailable: {reason}")
        if core.state is None or core.state.batch != batch:
            core.reset(None, batch=batch)
        self.core = core
        self.batch = batch
        cfg = core.cfg
        kmax, r = cfg.max_clusters, cfg.num_beams
        self.num_beams = r
        self.progress_slot = _PROGRESS  # the simulator stores the finished rows into ctl[progress_slot]
        self.scan = np.empty((batch, r), dtype=np.float32)  # this step's scan, fresh at each begin()
        self.pose = np.empty((batch, 3), dtype=np.float32)  # the robot pose of each scan (odom[:, :3])
        self._clusters = (np.empty((4, batch, kmax)), np.empty((batch, kmax), dtype=np.bool_))
        self._blocks: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # this step's outputs
        self._bind()
        self._result: torch.Tensor | None = None
        self._open = False
        self.steps = 0  # steps opened and closed
        self.helper_envs = 0  # environments the helper thread tracked over those steps
        self.serial_steps = 0  # steps left to the serial tracker while backing off
        self.backoffs = 0
        self.is_late = is_late
        self._late, self._backoff, self._backoff_left = 0.0, _BACKOFF_MIN, 0

    def _bind(self) -> None:
        """(Re)start the helper on the core's current state arrays."""
        core = self.core
        if core._arrays is None:
            assert core.state is not None  # created in __init__
            core._arrays = kernels.views(core.state, core.model)
        self._arrays = core._arrays
        cos, sin, factors, fmat, qmat = self._arrays[:5]
        c_xyr, c_valid = self._clusters
        self._args = (
            cos, sin, factors, self.pose, np.ones(self.batch, dtype=np.bool_), fmat, qmat,
            core._fp, core._ip, *self._arrays[5:], c_xyr[0], c_xyr[1], c_xyr[2], c_xyr[3], c_valid,
        )
        self._scratch = kernels.scratch(core.cfg.max_tracks, core.cfg.max_clusters, self.num_beams)
        # A fresh control block per helper (a stopped one keeps its own, with _STOP set).
        self.ctl = np.zeros(_CTL_SIZE, dtype=np.int64)
        self._addr = int(self.ctl.ctypes.data)  # the futex word: the low half of ctl[_EPOCH]
        self._pid = os.getpid()
        import numba

        # Compiled (or loaded from the cache) here, so that an error is raised in the caller's thread.
        _helper_loop.compile(tuple(numba.typeof(a) for a in (self.ctl, self._addr, *self._args)))
        self._thread = threading.Thread(
            target=_run_helper, args=(self.ctl, self._addr, *self._args), name="dugmr-tracker", daemon=True
        )
        self._thread.start()
        self._finalizer = weakref.finalize(self, _shutdown, self.ctl, self._addr, self._thread)

    def close(self) -> None:
        """Stop the helper thread (idempotent)."""
        self._finalizer()

    # --- the simulator's side ---------------------------------------------------------------------

    def begin(self) -> bool:
        """Open a step and wake the helper; False (and nothing opened) when the core's state is no longer
        the one bound here (the simulator then ray-casts as usual)."""
        if self.core.state is None or self.core.state.batch != self.batch:
            return False
        if self._backoff_left > 0:  # contended lately: serial for a while (see end())
            self._backoff_left -= 1
            self.serial_steps += 1
            return False
        if self._pid != os.getpid() or not self._thread.is_alive() or self.core._arrays is not self._arrays:
            self.close()  # forked child (no helper thread there), or a new state: start afresh
            self._bind()
        self._result = None
        # Fresh arrays for this step's scan and outputs (handed to TorchRL as they are: no copies).
        self.scan = np.empty((self.batch, self.num_beams), dtype=np.float32)
        self._blocks = kernels.output_blocks(self.batch, self.core.cfg.max_tracks)
        self._open = True
        _post(self.ctl, self._addr, self.scan, *self._blocks)
        return True

    def end(self, scan: torch.Tensor | None) -> None:
        """Close the step: track what the helper has not, wait for it; ``scan`` is the tensor the
        simulator returns for this step (None when the step failed before its scan was complete)."""
        if not self._open:
            return
        self._open = False
        if scan is None or int(self.ctl[_PROGRESS]) < self.batch:
            _cancel(self.ctl)
        here = _drain(self.ctl, self._scratch, *self._args)
        t0 = time.perf_counter()
        while not _wait_done(self.ctl, self.batch):
            if not self._thread.is_alive():  # it died inside an environment it had claimed
                raise RuntimeError("the tracker's helper thread died (its traceback is printed above)")
        self._contention(time.perf_counter() - t0)
        complete = int(self.ctl[_PROGRESS]) >= self.batch and not int(self.ctl[_CANCEL])
        self._result = scan if complete else None
        self.steps += 1
        self.helper_envs += self.batch - here

    def _contention(self, waited: float) -> None:
        """Back off to the serial tracker when the main thread keeps waiting for the helper.

        A helper that another process preempted in the middle of an environment holds the step up for a
        scheduler time slice (milliseconds): with a busy second core the overlap costs more than it saves
        (``scripts/bench_env.py --contend``). After frequent late joins (waits of more than ``_LATE_S`` by the
        default :attr:`is_late`: a preempted helper; on an idle machine they are rare and isolated) the next
        ``_backoff`` steps run serially; the length doubles while the contention lasts (up to
        ``_BACKOFF_MAX``) and starts again from ``_BACKOFF_MIN`` after a clean spell.
        """
        self._late = 0.9 * self._late + (1.0 if self.is_late(waited) else 0.0)
        if self._late > 3.0:  # four late joins in a row, or over 30 % of the last ~10 steps
            self._backoff_left = self._backoff
            self._backoff = min(2 * self._backoff, _BACKOFF_MAX)
            self._late = 0.0
            self.backoffs += 1
        elif self._late < 0.01:
            self._backoff = _BACKOFF_MIN

    # --- the tracker's side -----------------------------------------------------------------------

    def collect(self, scan: torch.Tensor) -> dict[str, torch.Tensor] | None:
        """The outputs (``Tracker`` key schema, fresh tensors) of the step that produced ``scan``, once;
        None if no step of this object produced that tensor (the caller then steps the core itself)."""
        if self._result is None or scan is not self._result:
            return None
        self._result = None
        self.core._raw_clusters = self._clusters  # read (and copied) only through TrackerCore.last_clusters
        f, i, v = self._blocks  # type: ignore[misc]
        out = kernels.output_views(f, i, v, self.batch, self.core.cfg.max_tracks)
        return {k: torch.from_numpy(a) for k, a in out.items()}

    def __reduce__(self) -> Any:  # a copy (deepcopy, pickling into a worker) has no helper thread
        return (_detached, ())


def _run_helper(*args: Any) -> None:
    """The helper thread's body: a 1 us timer slack (the default 50 us would blur its naps), then the loop."""
    try:
        import ctypes

        ctypes.CDLL(None).prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK, for this thread only
    except (OSError, AttributeError):  # pragma: no cover - not Linux: naps are only less precise
        pass
    _helper_loop(*args)


def _detached() -> None:
    return None


def _shutdown(ctl: np.ndarray, addr: int, thread: threading.Thread) -> None:
    if thread.is_alive():
        _stop(ctl, addr)
        thread.join(timeout=5.0)
