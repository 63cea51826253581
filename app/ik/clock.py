"""The solve's clock read inside compiled code, so that a whole solve (rounds, restarts and
their deadline) runs as one nogil call.

`monotonic()` is CLOCK_MONOTONIC through libc's clock_gettime, the clock time.perf_counter
reads on Linux: a deadline computed in Python as perf_counter() + budget is compared as is.
It calls the symbol by name (no ctypes address baked into the code), so numba's on-disk cache
of the kernels that use it stays valid across runs.
"""

from __future__ import annotations

import time

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

CLOCK_MONOTONIC = time.CLOCK_MONOTONIC


@intrinsic
def monotonic(typingctx):
    """Seconds on CLOCK_MONOTONIC (nopython only)."""

    def codegen(context, builder, signature, args):
        i64, f64 = ir.IntType(64), ir.DoubleType()
        timespec = ir.LiteralStructType([i64, i64])
        clock_gettime = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.IntType(32), [ir.IntType(32), timespec.as_pointer()]),
            "clock_gettime")
        ts = cgutils.alloca_once(builder, timespec)
        builder.call(clock_gettime, [ir.Constant(ir.IntType(32), CLOCK_MONOTONIC), ts])
        seconds = builder.sitofp(builder.load(cgutils.gep_inbounds(builder, ts, 0, 0)), f64)
        nanoseconds = builder.sitofp(builder.load(cgutils.gep_inbounds(builder, ts, 0, 1)), f64)
        return builder.fadd(seconds, builder.fmul(nanoseconds, ir.Constant(f64, 1e-9)))

    return types.float64(), codegen
