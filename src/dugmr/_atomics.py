"""Atomic int64 operations and a spin hint for numba kernels that share work between threads.

numba has no atomics of its own: these intrinsics emit LLVM's atomic instructions on one element of an
int64 array, so that a kernel running on a helper thread (``nogil``) and one on the main thread can hand
work over without the GIL: :func:`dugmr.sim.kernels.scan_publish` publishes each finished scan row with
``atomic_store``, and the optional tracker overlap (:mod:`dugmr.perception.overlap`, which holds the futex
and the other system calls) tracks the published rows on a helper thread.

numba's cache checks only the source file of the function it loads, so a cached kernel that uses these
keeps the old code after an edit here: clear the ``__pycache__`` folders after changing this module.
"""

from __future__ import annotations

from typing import Any

try:
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    AVAILABLE = True
except ImportError:  # pragma: no cover - numba is a declared dependency
    AVAILABLE = False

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
