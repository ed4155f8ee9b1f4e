"""Four robots side by side: the lane arithmetic of the compiled kernels.

A lane array is (rows, LANES), one column per lane.  ``ld`` reads a row as a tuple of LANES floats, the operators
below work on such tuples elementwise, ``st`` writes one back.  Written this way — every load of a row before any
store — LLVM's SLP vectoriser turns each operation into one AVX instruction; a plain loop over the lanes stays
scalar, because numba cannot tell LLVM that two arrays never overlap.  Numba leaves the SLP vectoriser off unless
NUMBA_SLP_VECTORIZE is set, so this module switches it on (before any kernel here is compiled); it changes how
fast code runs, never what it computes.
"""

from __future__ import annotations

from llvmlite import ir
from numba import njit, types
from numba.core import cgutils, config
from numba.extending import intrinsic

config.SLP_VECTORIZE = 1

LANES = 4  # robots integrated side by side: four doubles, one AVX2 register
ZERO = (0.0, 0.0, 0.0, 0.0)


_ROW = types.UniTuple(types.float64, LANES)


def _row_pointer(context, builder, aty, arr, i, ity):
    """Pointer to A[i, 0] of a C-contiguous 2-D float64 array."""
    zero = context.get_constant(types.intp, 0)
    idx = context.cast(builder, i, ity, types.intp)
    return cgutils.get_item_pointer(context, builder, aty, arr, [idx, zero], wraparound=False)


@intrinsic
def ld(typingctx, A, i):
    """Row i of the C-contiguous lane array A (rows, LANES) as a tuple.

    An intrinsic (four loads emitted directly) rather than a function: an inlined function taking an array costs a
    reference-count increment and decrement per call, which in the RHS would outweigh the arithmetic."""
    if not (isinstance(A, types.Array) and A.ndim == 2 and A.dtype == types.float64 and A.layout == "C"):
        return None
    sig = _ROW(A, i)

    def codegen(context, builder, sig, args):
        arr = context.make_array(sig.args[0])(context, builder, args[0])
        ptr = _row_pointer(context, builder, sig.args[0], arr, args[1], sig.args[1])
        vals = [builder.load(builder.gep(ptr, [ir.Constant(ir.IntType(64), k)])) for k in range(LANES)]
        return context.make_tuple(builder, _ROW, vals)

    return sig, codegen


@intrinsic
def st(typingctx, A, i, v):
    """Write the tuple v to row i of the C-contiguous lane array A (an intrinsic, as :func:`ld`)."""
    if not (isinstance(A, types.Array) and A.ndim == 2 and A.dtype == types.float64 and A.layout == "C"):
        return None
    if v != _ROW:
        return None
    sig = types.void(A, i, v)

    def codegen(context, builder, sig, args):
        arr = context.make_array(sig.args[0])(context, builder, args[0])
        ptr = _row_pointer(context, builder, sig.args[0], arr, args[1], sig.args[1])
        for k in range(LANES):
            builder.store(builder.extract_value(args[2], k), builder.gep(ptr, [ir.Constant(ir.IntType(64), k)]))
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True)
def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3])


@njit(cache=True)
def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2], a[3] - b[3])


@njit(cache=True)
def mul(a, b):
    return (a[0] * b[0], a[1] * b[1], a[2] * b[2], a[3] * b[3])


@njit(cache=True)
def scale(a, k):
    """a · k for a scalar k."""
    return (a[0] * k, a[1] * k, a[2] * k, a[3] * k)


@njit(cache=True)
def neg(a):
    return (-a[0], -a[1], -a[2], -a[3])
