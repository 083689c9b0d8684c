"""A vector helper for the k >= 2 correlation kernel, written as portable LLVM IR.

numba has no way to say "load four neighbouring cells as one vector", and LLVM's
auto-vectoriser does not find it in the unrolled scalar code (nine loads, eight
compares, eight adds per event). :func:`count_recent_3x3` emits it directly: one
unaligned ``<4 x i32>`` load per row, a vector compare, the lanes packed into a
bit mask and a population count. The IR is target-independent; LLVM lowers it to
whatever the host has (AVX-512 mask compares here, SSE/NEON elsewhere). Measured on
the development machine: the k = 2 decision loop goes from ~3.8 to ~3.2 ns per event.

numba caches the kernels that inline this helper under their own module's source
hash (``_stc.py``): after editing this file, change ``_stc.py`` too (or clear its
``__pycache__``), or the cached kernels keep the old code.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ["count_recent_3x3"]

_I32 = ir.IntType(32)
_I64 = ir.IntType(64)
_V4 = ir.VectorType(_I32, 4)
#: Lanes that count, three rows of four lanes at bits 0-3, 4-7, 8-11: columns x-1..x+1
#: of the rows above and below, x-1 and x+1 of the own row (lane 3 is the column x+2).
_NEIGHBOURS = 0b0111_0101_0111


@intrinsic
def count_recent_3x3(typingctx, ts, c, stride, lim):
    """Number of the 8 cells around ``ts[c]`` that hold a value ``>= lim``.

    Parameters
    ----------
    ts : 1-D C-contiguous int32 array
        A padded map, ``stride`` cells per row.
    c : integer
        Index of the centre cell; its own value is not counted.
    stride : integer
        Cells per row of the map.
    lim : int32
        The oldest value that counts.

    Notes
    -----
    Each row is read as four cells, ``x - 1 .. x + 2``: the map needs one readable
    cell after the last row's last cell (the fourth lane is read, never counted).
    No bounds are checked.
    """
    if not (isinstance(ts, types.Array) and ts.dtype == types.int32 and ts.ndim == 1 and ts.layout == "C"):
        return None
    if not all(isinstance(a, types.Integer) for a in (c, stride, lim)):
        return None
    sig = types.int64(ts, c, stride, lim)

    def codegen(context, builder, signature, args):
        ts_val, c_val, s_val, lim_val = args
        data = context.make_array(signature.args[0])(context, builder, ts_val).data
        c64 = context.cast(builder, c_val, signature.args[1], types.int64)
        s64 = context.cast(builder, s_val, signature.args[2], types.int64)
        lim32 = context.cast(builder, lim_val, signature.args[3], types.int32)
        splat = cgutils.get_null_value(_V4)
        for lane in range(4):
            splat = builder.insert_element(splat, lim32, ir.Constant(_I32, lane))
        one = ir.Constant(_I64, 1)
        masks = []
        for row_start in (builder.sub(c64, s64), c64, builder.add(c64, s64)):
            ptr = builder.gep(data, [builder.sub(row_start, one)])
            row = builder.load(builder.bitcast(ptr, _V4.as_pointer()), align=4)
            recent = builder.icmp_signed(">=", row, splat)
            masks.append(builder.zext(builder.bitcast(recent, ir.IntType(4)), _I32))
        bits = builder.or_(masks[0], builder.shl(masks[1], ir.Constant(_I32, 4)))
        bits = builder.or_(bits, builder.shl(masks[2], ir.Constant(_I32, 8)))
        bits = builder.and_(bits, ir.Constant(_I32, _NEIGHBOURS))
        ctpop = builder.module.declare_intrinsic("llvm.ctpop", [_I32])
        return builder.zext(builder.call(ctpop, [bits]), _I64)

    return sig, codegen
