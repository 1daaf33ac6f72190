"""Optional: track each environment's scan on a second core while the simulator ray-casts the next ones.

Off by default (``TrackerConfig.overlap``, ``perception.overlap`` in ``conf/perception/tracker.yaml``). It
pays only where a second core is idle; ``python -m dugmr.speed.tracker_overhead 64`` says whether it
does on the machine at hand (the overhead with and without it, timed in the same alternating blocks; see
docs/benchmarks.md).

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

Everything of it lives here: the system calls (:mod:`.syscalls`), the control block, timing constants and
kernels of the two threads' protocol (:mod:`.kernels`), their numba cache (:mod:`.cache`), the helper thread
(:mod:`.helper`) and the decision whether a Tracker can use it (:mod:`.attach`). The rest of dugmr knows two
one-method hooks, both implemented by :class:`TrackerOverlap`:

- the simulator's scan hook, ``cast(pose, publish) -> scan | None``
  (:meth:`dugmr.sim.env.NavEnv.set_scan_hook`);
- the Tracker's step hook, ``collect(scan) -> outputs | None``
  (:attr:`dugmr.perception.transform.Tracker.step_hook`), set from :func:`attach` at the first full reset.
"""

from __future__ import annotations

from dugmr.perception.overlap.attach import attach
from dugmr.perception.overlap.helper import TrackerOverlap, late_by_the_clock, usable
from dugmr.perception.overlap.kernels import AVAILABLE

__all__ = ["AVAILABLE", "TrackerOverlap", "attach", "late_by_the_clock", "usable"]
