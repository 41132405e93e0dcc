"""How the engine's units are compiled. Every jitted function of the engine and the memory
system is nopython, cached on disk (cache=True) and compiled *without numba's reference-counting
runtime* (_nrt=False): the engine allocates nothing, device.py owns every array for the duration
of a launch, so the incref/decref calls numba would otherwise place around every array it passes
or takes from a record (thousands of call sites in the cycle loop, measured: they cost more than
the simulation) are not emitted at all.

`unit` compiles a unit as a function of its own (called: memory levels, once per transaction);
`inline_unit` inlines it into its caller at numba-IR level (the hot units of the cycle loop).
With SIMT_SIM_NOINLINE=1 in the environment inline units stay functions of their own, so that a
profiler can name them (experiments/profile_engine.py; about 2x slower: use a separate
NUMBA_CACHE_DIR, as that script does, because numba's cache does not key on this switch).

`prefetch_row` is an intrinsic that emits LLVM's prefetch for a register row: a hint to the host's
caches that changes no value.
"""
from __future__ import annotations

import os

from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

unit = njit(cache=True, _nrt=False)
inline_unit = unit if os.environ.get("SIMT_SIM_NOINLINE") == "1" else njit(cache=True, _nrt=False, inline="always")


@intrinsic
def prefetch_row(typingctx, arr, i, j):
    """A hint to the host CPU: start loading the row arr[i, j, :] of a (., ., 32) uint32 array, two
    64-B lines (LLVM's llvm.prefetch: read, high locality). No effect on any result: a prefetch never faults
    and changes no value. The engine uses it for the registers of a warp's next instruction, which
    is issued after the other schedulers' visits have evicted them from the host's caches."""
    sig = types.void(arr, i, j)

    def codegen(context, builder, sig, args):
        aryty = sig.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        ii = context.cast(builder, args[1], sig.args[1], types.intp)
        jj = context.cast(builder, args[2], sig.args[2], types.intp)
        i8p = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
                                            "llvm.prefetch.p0")
        for lane in (0, 16):  # a row of 32 lanes x 4 B is two 64-B lines
            k = context.get_constant(types.intp, lane)
            ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [ii, jj, k], wraparound=False)
            builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return sig, codegen
