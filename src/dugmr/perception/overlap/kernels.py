"""The overlapped tracker's protocol, in numba: a control block shared by two threads and the kernels on it.

One int64 array, ``ctl``, is all that the main thread and the helper thread share besides the tracker
state: the step counter (``_EPOCH``, whose low 32 bits are the futex word), the rows the simulator has
published (``_PROGRESS``, stored by :func:`dugmr.sim.kernels.scan_publish`), the next environment to claim
(``_NEXT``), the environments done (``_DONE``), the stop and cancel flags, the helper's sleep state, the
timing of recent steps, this step's array addresses and the helper's nap ``timespec``. The main thread opens
a step with :func:`_post`, takes what is left with :func:`_drain`, and waits for the helper's last
environment with :func:`_wait_done`; :func:`_cancel` gives up rows a failed step never published and
:func:`_stop` ends :func:`_helper_loop`. Each environment is claimed once (``atomic_add`` on ``_NEXT``) and
tracked by :func:`dugmr.perception.kernels._step_env`, the serial kernel's own per-environment function.
"""

from __future__ import annotations

import numpy as np

from dugmr.perception.kernels import AVAILABLE as _NUMBA
from dugmr.perception.overlap.cache import CACHE
from dugmr.perception.overlap.syscalls import AVAILABLE as _SYSCALLS

AVAILABLE = _NUMBA and _SYSCALLS  # numba, and the futex of Linux x86-64

# Control block: one int64 per 64-byte line, so that the two threads' counters do not share a cache line.
_EPOCH, _PROGRESS, _NEXT, _DONE, _STOP, _SLEEPING, _CANCEL, _BEGIN, _PERIOD, _AT, _TS = (8 * i for i in range(11))
# This step's arrays, by address (one line, written by the main thread before a step opens).
_SCAN_AT, _FLOATS_AT, _INTS_AT, _BOOLS_AT = _AT, _AT + 1, _AT + 2, _AT + 3
_CTL_SIZE = 88
# The helper's wait between steps: it naps on futex timeouts of at most _NAP_US until _MARGIN_US before the
# next step is due (from the shortest recent step period), then spins up to _WINDOW_US past due, then polls
# with naps; after _IDLE_US without a step it sleeps until woken. So the main thread almost never pays for
# a wake-up (a futex wake of a sleeping thread cost the waker ~20 us, with ~60 us latency, by ad-hoc timers on the
# development VM), and a late helper joins the step within about a nap.
_MARGIN_US, _WINDOW_US, _NAP_US, _IDLE_US = 150, 300, 200, 20000
_NAP, _IDLE = 1, 2  # values of ctl[_SLEEPING]
_SPIN_LIMIT = 1 << 24  # pause instructions (~0.1-1 s) between checks that the helper thread lives

if AVAILABLE:
    from numba import carray, njit

    from dugmr._atomics import atomic_add, atomic_load, atomic_store, cpu_relax
    from dugmr.perception.kernels import _F_AGE, _F_COV, _F_MEAN, _F_ODOM, _step_env, scratch
    from dugmr.perception.overlap.syscalls import address_to_voidptr, futex_wait, futex_wake, monotonic_ns

    @njit(nogil=True, cache=CACHE)
    def _drain(  # pragma: no cover - compiled
        ctl, sc,
        cos, sin, factors, pose, active, fmat, qmat, chain, fp, ip,
        x, p, alive, confirmed, moving, hits, streak, misses, age, tid, birth, static, xm, pm, mu, next_id, tick,
        smap, c_x, c_y, c_rng, c_frac, c_valid,
    ):
        """Claim environments until none is left; track each once its scan row is published. A claimed
        row that is never published (the step was cancelled) is skipped. Returns the environments done."""
        n = alive.shape[0]
        count = 0
        while True:
            b = atomic_add(ctl, _NEXT, 1)
            if b >= n:
                return count
            ready = True
            while atomic_load(ctl, _PROGRESS) <= b:
                if atomic_load(ctl, _CANCEL) != 0:
                    ready = False
                    break
                cpu_relax()
            if ready:
                # This step's scan and outputs: fresh arrays, by address (written before the epoch moved).
                # Read for each environment: the last claim of a drain can belong to the next step already.
                m = alive.shape[1]
                nm = n * m
                f32 = np.float32
                scan = carray(address_to_voidptr(ctl[_SCAN_AT]), (n, cos.shape[0]), f32)
                fa, ia, va = ctl[_FLOATS_AT], ctl[_INTS_AT], ctl[_BOOLS_AT]  # the blocks of output_blocks
                _step_env(
                    b, sc,
                    scan, cos, sin, factors, pose, active, fmat, qmat, chain, fp, ip,
                    x, p, alive, confirmed, moving, hits, streak, misses, age, tid, birth, static, xm, pm, mu,
                    next_id, tick,
                    smap, c_x, c_y, c_rng, c_frac, c_valid,
                    carray(address_to_voidptr(fa + 4 * _F_MEAN * nm), (n, m, 4), f32),
                    carray(address_to_voidptr(fa + 4 * _F_COV * nm), (n, m, 4, 4), f32),
                    carray(address_to_voidptr(va), (n, m), np.bool_),
                    carray(address_to_voidptr(ia), (n, m), np.int64),
                    carray(address_to_voidptr(fa + 4 * _F_AGE * nm), (n, m), f32),
                    carray(address_to_voidptr(ia + 8 * nm), (n, m), np.int64),
                    carray(address_to_voidptr(va + nm), (n, m), np.bool_),
                    carray(address_to_voidptr(fa + 4 * _F_ODOM * nm), (n, m, 4), f32),
                )
            atomic_add(ctl, _DONE, 1)
            count += 1

    @njit(nogil=True, cache=CACHE)
    def _helper_loop(  # pragma: no cover - compiled
        ctl, addr,
        cos, sin, factors, pose, active, fmat, qmat, chain, fp, ip,
        x, p, alive, confirmed, moving, hits, streak, misses, age, tid, birth, static, xm, pm, mu, next_id, tick,
        smap, c_x, c_y, c_rng, c_frac, c_valid,
    ):
        """The helper thread: sleep until the epoch moves, drain that step, repeat until ``_STOP``."""
        sc = scratch(alive.shape[1], c_valid.shape[1], cos.shape[0])
        seen = atomic_load(ctl, _EPOCH)
        tpu = 1000  # monotonic_ns ticks per microsecond
        ts = addr + 8 * _TS  # the nap's struct timespec lives in ctl
        while True:
            # (_STOP is checked too: a stop posted before this thread first read the epoch is not missed.)
            while atomic_load(ctl, _EPOCH) == seen and atomic_load(ctl, _STOP) == 0:
                now = monotonic_ns()
                period = atomic_load(ctl, _PERIOD)
                begun = atomic_load(ctl, _BEGIN)
                due = begun + period
                if period > 0 and now < due - _MARGIN_US * tpu:  # early: nap towards the next step
                    nap = min((due - _MARGIN_US * tpu - now) // tpu, _NAP_US)
                elif period > 0 and now < due + _WINDOW_US * tpu:  # the step is due: spin
                    cpu_relax()
                    continue
                elif now < begun + _IDLE_US * tpu:  # a slow step: poll with short naps
                    nap = _NAP_US
                else:
                    nap = 0
                if nap > 0:
                    ctl[_TS] = 0
                    ctl[_TS + 1] = nap * 1000
                    atomic_store(ctl, _SLEEPING, _NAP)
                    if atomic_load(ctl, _EPOCH) == seen:
                        futex_wait(addr, seen & 0xFFFFFFFF, ts)
                else:  # no step for a while: sleep until the main thread wakes us
                    atomic_store(ctl, _SLEEPING, _IDLE)
                    if atomic_load(ctl, _EPOCH) == seen:  # re-checked after the flag: no lost wake
                        futex_wait(addr, seen & 0xFFFFFFFF, 0)
                atomic_store(ctl, _SLEEPING, 0)
            if atomic_load(ctl, _STOP) != 0:
                return
            seen = atomic_load(ctl, _EPOCH)
            _drain(
                ctl, sc,
                cos, sin, factors, pose, active, fmat, qmat, chain, fp, ip,
                x, p, alive, confirmed, moving, hits, streak, misses, age, tid, birth, static, xm, pm, mu,
                next_id, tick,
                smap, c_x, c_y, c_rng, c_frac, c_valid,
            )

    @njit(nogil=True, cache=CACHE)
    def _post(ctl, addr, scan, floats, ints, bools):  # pragma: no cover - compiled
        """Open a step: this step's arrays, the period estimate, counters to zero (progress first: a claim
        made now must wait for the new rows), a new epoch, and a wake-up only if the helper sleeps without
        a timeout."""
        ctl[_SCAN_AT] = scan.ctypes.data
        ctl[_FLOATS_AT] = floats.ctypes.data
        ctl[_INTS_AT] = ints.ctypes.data
        ctl[_BOOLS_AT] = bools.ctypes.data
        now = monotonic_ns()
        last = ctl[_BEGIN]
        if last > 0:
            gap = now - last
            period = ctl[_PERIOD]
            # The shortest recent gap, drifting up 1.5 % a step: the helper must be awake for the fast steps
            # (a longer one, e.g. with resets or after a pause, only costs it a longer spin).
            if period == 0 or gap < period:
                period = gap
            else:
                period = min(period + period // 64, gap)
            atomic_store(ctl, _PERIOD, period)
        atomic_store(ctl, _BEGIN, now)
        atomic_store(ctl, _PROGRESS, 0)
        atomic_store(ctl, _CANCEL, 0)
        atomic_store(ctl, _DONE, 0)
        atomic_store(ctl, _NEXT, 0)
        atomic_add(ctl, _EPOCH, 1)
        if atomic_load(ctl, _SLEEPING) == _IDLE:
            futex_wake(addr)

    @njit(nogil=True, cache=CACHE)
    def _stop(ctl, addr):  # pragma: no cover - compiled
        atomic_store(ctl, _STOP, 1)
        atomic_add(ctl, _EPOCH, 1)
        futex_wake(addr)

    @njit(nogil=True, cache=CACHE)
    def _cancel(ctl):  # pragma: no cover - compiled
        """Rows not published by now never will be: claims waiting for them give up."""
        atomic_store(ctl, _CANCEL, 1)

    @njit(nogil=True, cache=CACHE)
    def _wait_done(ctl, n):  # pragma: no cover - compiled
        """After the main thread's drain every environment is claimed: wait for the helper's last one.
        False if the helper made no progress for ``_SPIN_LIMIT`` spins."""
        spins = 0
        last = -1
        while True:
            done = atomic_load(ctl, _DONE)
            if done >= n:
                return True
            if done != last:
                last = done
                spins = 0
            spins += 1
            if spins > _SPIN_LIMIT:
                return False
            cpu_relax()

