"""The Linux x86-64 system calls of the overlapped tracker: a futex, the monotonic clock, the timer slack.

``futex_wait`` and ``futex_wake`` let the helper thread sleep in the kernel between steps instead of
spinning; ``monotonic_ns`` times its naps; ``address_to_voidptr`` turns the addresses in the control block
into arrays (``numba.carray``). They are numba intrinsics, callable from ``nogil`` kernels.
:func:`set_timer_slack` is called once, from Python, on the helper thread. Elsewhere than Linux x86-64
``AVAILABLE`` is False and the tracker runs serially.

numba's cache checks only the source file of the function it loads; the kernels that inline these are
cached with this file among their dependencies (:mod:`dugmr.perception.overlap.cache`).
"""

from __future__ import annotations

import platform
import sys
from typing import Any

# Numbers of this ABI (linux/futex.h, asm/unistd_64.h, linux/prctl.h).
FUTEX_WAIT_PRIVATE, FUTEX_WAKE_PRIVATE = 128, 129
_SYS_FUTEX_X86_64 = 202
_PR_SET_TIMERSLACK = 29

try:
    from llvmlite import ir
    from numba import njit, types
    from numba.core import cgutils
    from numba.extending import intrinsic

    _NUMBA = True
except ImportError:  # pragma: no cover - numba is a declared dependency
    _NUMBA = False

AVAILABLE = _NUMBA and sys.platform.startswith("linux") and platform.machine() == "x86_64"


def set_timer_slack(ns: int) -> bool:
    """``prctl(PR_SET_TIMERSLACK, ns)`` for the calling thread: how late the kernel may fire its timers
    (default 50 us, which would blur 200 us naps). False where it is not available (naps are then only
    less precise)."""
    try:
        import ctypes

        return ctypes.CDLL(None).prctl(_PR_SET_TIMERSLACK, int(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return False


if AVAILABLE:

    def _intrinsic(fn: Any) -> Any:
        # Typed Any: an intrinsic's Python signature (typingctx first) is not the one kernels call.
        return intrinsic(fn)

    @_intrinsic
    def _futex(typingctx, addr, op, val, timeout):  # type: ignore[no-untyped-def]
        """``syscall(SYS_futex, addr, op, val, timeout)`` (``timeout``: the address of a relative
        ``struct timespec``, or 0) through libc's ``syscall`` symbol: declared, not a ctypes pointer, so the
        kernels that sleep stay cacheable. Returns the kernel's result."""

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            i64 = ir.IntType(64)
            fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(i64, [i64], var_arg=True), "syscall")
            return builder.call(fn, [ir.Constant(i64, _SYS_FUTEX_X86_64), *args])

        return types.int64(types.int64, types.int64, types.int64, types.int64), codegen

    @_intrinsic
    def address_to_voidptr(typingctx, addr):  # type: ignore[no-untyped-def]
        """An int64 address as a ``void *`` for ``numba.carray`` (arrays handed over between threads)."""

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            return builder.inttoptr(args[0], ir.IntType(8).as_pointer())

        return types.voidptr(types.int64), codegen

    @_intrinsic
    def monotonic_ns(typingctx):  # type: ignore[no-untyped-def]
        """``clock_gettime(CLOCK_MONOTONIC)`` in nanoseconds (libc's symbol, a vDSO call: tens of ns)."""

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            i32, i64 = ir.IntType(32), ir.IntType(64)
            ts = cgutils.alloca_once(builder, ir.ArrayType(i64, 2))
            fn = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(i32, [i32, i64.as_pointer()]), "clock_gettime"
            )
            first = builder.gep(ts, [ir.Constant(i32, 0), ir.Constant(i32, 0)])
            builder.call(fn, [ir.Constant(i32, 1), first])  # CLOCK_MONOTONIC
            sec = builder.load(first)
            nsec = builder.load(builder.gep(ts, [ir.Constant(i32, 0), ir.Constant(i32, 1)]))
            return builder.add(builder.mul(sec, ir.Constant(i64, 1_000_000_000)), nsec)

        return types.int64(), codegen

    @njit(nogil=True, inline="always")
    def futex_wait(addr, expected, timeout=0):  # pragma: no cover - compiled
        """Sleep while the 32-bit word at address ``addr`` holds ``expected`` (returns at once if it does
        not; may return spuriously: callers re-check their condition), at most for the relative
        ``struct timespec`` at address ``timeout`` (0: no limit)."""
        _futex(addr, FUTEX_WAIT_PRIVATE, expected, timeout)

    @njit(nogil=True, inline="always")
    def futex_wake(addr):  # pragma: no cover - compiled
        """Wake the threads sleeping on the 32-bit word at address ``addr``."""
        _futex(addr, FUTEX_WAKE_PRIVATE, 2**30, 0)
