"""``TrackerOverlap``: the helper thread, and the one object that both the simulator and the Tracker call.

It is the simulator's scan hook (:meth:`cast`, see :meth:`dugmr.sim.env.NavEnv.set_scan_hook`) and the
Tracker's step hook (:meth:`collect`, see :attr:`dugmr.perception.transform.Tracker.step_hook`); the rest of
this module is the helper thread's life (start, restart on a new state or after a fork, stop) and the
contention back-off.
"""

from __future__ import annotations

import os
import threading
import time
import weakref
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from dugmr._numba import parallel_chunks
from dugmr.perception import kernels
from dugmr.perception.overlap.kernels import _CANCEL, _CTL_SIZE, _PROGRESS, AVAILABLE
from dugmr.perception.overlap.syscalls import set_timer_slack

if AVAILABLE:
    from dugmr.perception.overlap.kernels import _cancel, _drain, _helper_loop, _post, _stop, _wait_done

# Contention back-off (TrackerOverlap._contention): a join that waits longer than this for the helper is late.
_LATE_S, _BACKOFF_MIN, _BACKOFF_MAX = 300e-6, 64, 4096
_TIMER_SLACK_NS = 1000  # the helper thread's timer slack: 1 us instead of the default 50 us


def late_by_the_clock(waited: float) -> bool:
    """The default contention signal (:attr:`TrackerOverlap.is_late`): a join that waited more than ``_LATE_S``."""
    return waited > _LATE_S


def usable(core: Any, batch: int) -> str | None:
    """Why ``core`` (a :class:`~dugmr.perception.transform.TrackerCore`) cannot overlap with the simulator at
    this batch size (None when it can)."""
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
    """A helper thread that steps ``core`` on the scan rows while the simulator casts them.

    In a step, :meth:`cast` (the simulator's scan hook) opens the step, lets the simulator ray-cast and
    noise environment after environment (its ``publish``), tracks on the main thread the environments the
    helper has not claimed, and waits for the helper's last one; so no tracker work is left outstanding
    when the simulator's step returns. :meth:`collect` (the Tracker's step hook) then hands over the outputs
    of the step that produced the scan it is given. Environments are independent and both threads run the
    serial kernel's per-environment function, so the outputs are the serial tracker's, bit for bit.

    Args:
        core: the tracker (a :class:`~dugmr.perception.transform.TrackerCore`; its state is created for
            ``batch`` environments if it is missing). Used through its public members only.
        batch: B.
        is_late: the contention signal of the back-off (:meth:`_contention`; the attribute :attr:`is_late`):
            called once per closed step with the seconds the join waited for the helper (``time.perf_counter``),
            True marks the join late. The default, :func:`late_by_the_clock`, is the production rule; tests
            pin it (``lambda waited: False``: never backs off, whatever the machine's load) or script it.
    """

    def __init__(self, core: Any, batch: int, is_late: Callable[[float], bool] = late_by_the_clock):
        reason = usable(core, batch)
        if reason is not None:
            raise RuntimeError(f"tracker overlap unavailable: {reason}")
        if core.state is None or core.state.batch != batch:
            core.reset(None, batch=batch)
        self.core = core
        self.batch = batch
        cfg = core.cfg
        self.num_beams = cfg.num_beams
        self.pose = np.empty((batch, 3), dtype=np.float32)  # the robot pose of each scan (odom[:, :3])
        self._clusters = (np.empty((4, batch, cfg.max_clusters)), np.empty((batch, cfg.max_clusters), dtype=np.bool_))
        self._blocks: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # this step's outputs
        self._bind()
        self._result: torch.Tensor | None = None
        self.steps = 0  # steps opened and closed
        self.helper_envs = 0  # environments the helper thread tracked over those steps
        self.serial_steps = 0  # steps left to the serial tracker while backing off
        self.backoffs = 0
        self.is_late = is_late
        self._late, self._backoff, self._backoff_left = 0.0, _BACKOFF_MIN, 0

    def _bind(self) -> None:
        """(Re)start the helper on the core's current state arrays."""
        core = self.core
        arrays, fp, ip = core.kernel_inputs()
        self._arrays = arrays
        cos, sin, factors, fmat, qmat, chain = arrays[:6]
        c_xyr, c_valid = self._clusters
        self._args = (
            cos, sin, factors, self.pose, np.ones(self.batch, dtype=np.bool_), fmat, qmat, chain,
            fp, ip, *arrays[6:], c_xyr[0], c_xyr[1], c_xyr[2], c_xyr[3], c_valid,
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

    # --- the simulator's scan hook ----------------------------------------------------------------

    def cast(
        self, pose: np.ndarray, publish: Callable[[np.ndarray, np.ndarray, int], None]
    ) -> torch.Tensor | None:
        """One step's scan, tracked while it is cast: ``publish(out, progress, slot)`` ray-casts every
        environment into ``out`` [B, R] and stores ``b + 1`` into ``progress[slot]`` once row ``b`` is final.

        Returns the scan tensor (a fresh array each step), or None without calling ``publish`` when this
        step is left to the serial tracker (backing off, another batch size, or a state that is no longer
        the core's): the simulator then casts as usual. If ``publish`` raises, the rows it did not publish
        are cancelled, the helper is waited for, and the error propagates.
        """
        if pose.shape != (self.batch, 3) or self.core.state is None or self.core.state.batch != self.batch:
            return None
        if self._backoff_left > 0:  # contended lately: serial for a while (see _contention)
            self._backoff_left -= 1
            self.serial_steps += 1
            return None
        arrays, _, _ = self.core.kernel_inputs()
        if self._pid != os.getpid() or not self._thread.is_alive() or arrays is not self._arrays:
            self.close()  # forked child (no helper thread there), or a new state: start afresh
            self._bind()
        self._result = None
        np.copyto(self.pose, pose)
        # Fresh arrays for this step's scan and outputs (handed to TorchRL as they are: no copies).
        scan = np.empty((self.batch, self.num_beams), dtype=np.float32)
        self._blocks = kernels.output_blocks(self.batch, self.core.cfg.max_tracks)
        _post(self.ctl, self._addr, scan, *self._blocks)
        published = False
        try:
            publish(scan, self.ctl, _PROGRESS)
            published = True
        finally:
            self._join(published)
        self._result = torch.from_numpy(scan)
        return self._result

    def _join(self, published: bool) -> None:
        """Close the step: track what the helper has not claimed, then wait for its last environment."""
        if not published or int(self.ctl[_PROGRESS]) < self.batch:
            _cancel(self.ctl)  # rows not published by now never will be
        here = _drain(self.ctl, self._scratch, *self._args)
        t0 = time.perf_counter()
        while not _wait_done(self.ctl, self.batch):
            if not self._thread.is_alive():  # it died inside an environment it had claimed
                raise RuntimeError("the tracker's helper thread died (its traceback is printed above)")
        self._contention(time.perf_counter() - t0)
        self.steps += 1
        self.helper_envs += self.batch - here
        if int(self.ctl[_CANCEL]):
            self._blocks = None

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

    # --- the Tracker's step hook ------------------------------------------------------------------

    def collect(self, scan: torch.Tensor) -> dict[str, torch.Tensor] | None:
        """The outputs (``Tracker`` key schema, fresh tensors) of the step that produced ``scan``, once;
        None if no completed step of this object produced that tensor (the caller then steps the core)."""
        if self._result is None or scan is not self._result or self._blocks is None:
            return None
        self._result = None
        self.core.record_clusters(self._clusters)
        f, i, v = self._blocks
        out = kernels.output_views(f, i, v, self.batch, self.core.cfg.max_tracks)
        return {k: torch.from_numpy(a) for k, a in out.items()}

    def __reduce__(self) -> Any:  # a copy (deepcopy, pickling into a worker) has no helper thread
        return (_detached, ())


def _run_helper(*args: Any) -> None:
    """The helper thread's body: a 1 us timer slack (the default 50 us would blur its naps), then the loop."""
    set_timer_slack(_TIMER_SLACK_NS)
    _helper_loop(*args)


def _detached() -> None:
    return None


def _shutdown(ctl: np.ndarray, addr: int, thread: threading.Thread) -> None:
    if thread.is_alive():
        _stop(ctl, addr)
        thread.join(timeout=5.0)
