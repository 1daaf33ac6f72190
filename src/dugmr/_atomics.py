"""Atomic int64 operations, a spin hint and a futex for numba kernels that share work between threads.

numba has no atomics of its own: these intrinsics emit LLVM's atomic instructions on one element of an
int64 array, so that a kernel running on a helper thread (``nogil``) and one on the main thread can hand
work over without the GIL. :mod:`dugmr.perception.overlap` uses them to track each environment's scan
while the simulator is still ray-casting the next ones.

numba's cache checks only the source file of the function it loads, so a cached kernel that uses these
keeps the old code after an edit here: clear the ``__pycache__`` folders after changing this module.

``futex_wait`` and ``futex_wake`` let a waiting thread sleep in the kernel instead of spinning. They are
Linux system calls (``FUTEX_AVAILABLE`` is False elsewhere, and the callers then run serially).
"""

from __future__ import annotations

import platform
import sys
from typing import Any

try:
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    AVAILABLE = True
except ImportError:  # pragma: no cover - numba is a declared dependency
    AVAILABLE = False

FUTEX_WAIT_PRIVATE, FUTEX_WAKE_PRIVATE = 128, 129
_SYS_FUTEX_X86_64 = 202
FUTEX_AVAILABLE = AVAILABLE and sys.platform.startswith("linux") and platform.machine() == "x86_64"

if AVAILABLE:

    def _intrinsic(fn: Any) -> Any:
        # Typed Any: an intrinsic's Python signature (typingctx first) is not the one kernels call.
        return intrinsic(fn)

    def _element_pointer(context, builder, signature, args):  # type: ignore[no-untyped-def]
        arr_t = signature.args[0]
        ary = context.make_array(arr_t)(context, builder, args[0])
        return cgutils.get_item_pointer(context, builder, arr_t, ary, [args[1]])

    @_intrinsic
    def atomic_add(typingctx, arr, idx, val):  # type: ignore[no-untyped-def]
        """``arr[idx] += val`` atomically (sequentially consistent); returns the value before."""

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            ptr = _element_pointer(context, builder, signature, args)
            return builder.atomic_rmw("add", ptr, args[2], "seq_cst")

        return types.int64(arr, idx, val), codegen

    @_intrinsic
    def atomic_load(typingctx, arr, idx):  # type: ignore[no-untyped-def]
        """``arr[idx]`` read atomically (sequentially consistent: later reads see what the writer wrote
        before its store)."""

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            return builder.load_atomic(_element_pointer(context, builder, signature, args), "seq_cst", 8)

        return types.int64(arr, idx), codegen

    @_intrinsic
    def atomic_store(typingctx, arr, idx, val):  # type: ignore[no-untyped-def]
        """``arr[idx] = val`` atomically (sequentially consistent: everything written before is visible to
        a thread that reads this value)."""

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            builder.store_atomic(args[2], _element_pointer(context, builder, signature, args), "seq_cst", 8)
            return context.get_dummy_value()

        return types.void(arr, idx, val), codegen

    @_intrinsic
    def cpu_relax(typingctx):  # type: ignore[no-untyped-def]
        """A spin-wait hint (x86 ``pause``; nothing elsewhere)."""

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            import platform

            if platform.machine() in ("x86_64", "AMD64", "i686"):
                fn = builder.module.declare_intrinsic("llvm.x86.sse2.pause", fnty=ir.FunctionType(ir.VoidType(), []))
                builder.call(fn, [])
            return context.get_dummy_value()

        return types.void(), codegen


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

    from numba import njit

    @njit(nogil=True, cache=True, inline="always")
    def futex_wait(addr, expected, timeout=0):  # pragma: no cover - compiled
        """Sleep while the 32-bit word at address ``addr`` holds ``expected`` (returns at once if it does
        not; may return spuriously: callers re-check their condition), at most for the relative
        ``struct timespec`` at address ``timeout`` (0: no limit)."""
        _futex(addr, FUTEX_WAIT_PRIVATE, expected, timeout)

    @njit(nogil=True, cache=True, inline="always")
    def futex_wake(addr):  # pragma: no cover - compiled
        """Wake the threads sleeping on the 32-bit word at address ``addr``."""
        _futex(addr, FUTEX_WAKE_PRIVATE, 2**30, 0)
