"""A vector helper for the correlation kernels, written as portable LLVM IR.

numba has no way to say "load the neighbouring cells of a row as one vector", and
LLVM's auto-vectoriser does not find it in scalar code (nine loads, eight compares,
eight adds per event at radius 1). :func:`count_recent` emits it directly: one
unaligned vector load per row (4 lanes for radius 1, 8 for radius 2 and 3), a
vector compare, the lanes packed into a bit mask and a population count. The IR is
target-independent; LLVM lowers it to whatever the host has (AVX-512 mask compares
here, SSE/NEON elsewhere). Measured on the development machine: the k = 2 decision
loop goes from ~3.8 to ~3.2 ns per event at radius 1.

numba caches the kernels that inline this helper under their own module's source
hash (``_stc.py``): after editing this file, change ``_stc.py`` too (or clear its
``__pycache__``), or the cached kernels keep the old code.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ["count_recent", "LANES"]

_I32 = ir.IntType(32)
_I64 = ir.IntType(64)

#: Vector lanes read per row, by radius (the row's 2r + 1 cells, rounded up).
LANES = {1: 4, 2: 8, 3: 8}


@intrinsic
def count_recent(typingctx, ts, c, stride, lim, radius):
    """Number of the ``(2r + 1)² − 1`` cells around ``ts[c]`` that hold a value ``>= lim``.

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
    radius : 1, 2 or 3, a compile-time constant
        Neighbourhood radius ``r``.

    Notes
    -----
    Each row is read as :data:`LANES` cells from column ``x - r`` on: the map needs
    ``LANES[r] - 2r - 1`` readable cells after the last row's last cell (they are
    read, never counted). No bounds are checked.
    """
    if not (isinstance(ts, types.Array) and ts.dtype == types.int32 and ts.ndim == 1 and ts.layout == "C"):
        return None
    if not all(isinstance(a, types.Integer) for a in (c, stride, lim)):
        return None
    if not isinstance(radius, types.IntegerLiteral) or radius.literal_value not in LANES:
        return None  # numba retries with the literal value of a constant radius
    r = radius.literal_value
    lanes = LANES[r]
    vec = ir.VectorType(_I32, lanes)
    bits_t = _I32 if (2 * r + 1) * lanes <= 32 else _I64
    # lanes that count: the row's 2r + 1 cells, in the own row all but the own cell
    row_bits = (1 << (2 * r + 1)) - 1
    counted = 0
    for dv in range(2 * r + 1):
        counted |= (row_bits & ~(1 << r) if dv == r else row_bits) << (dv * lanes)
    sig = types.int64(ts, c, stride, lim, radius)

    def codegen(context, builder, signature, args):
        ts_val, c_val, s_val, lim_val, _ = args
        data = context.make_array(signature.args[0])(context, builder, ts_val).data
        c64 = context.cast(builder, c_val, signature.args[1], types.int64)
        s64 = context.cast(builder, s_val, signature.args[2], types.int64)
        lim32 = context.cast(builder, lim_val, signature.args[3], types.int32)
        splat = cgutils.get_null_value(vec)
        for lane in range(lanes):
            splat = builder.insert_element(splat, lim32, ir.Constant(_I32, lane))
        bits = ir.Constant(bits_t, 0)
        for dv in range(2 * r + 1):
            row_start = builder.add(c64, builder.mul(s64, ir.Constant(_I64, dv - r)))
            ptr = builder.gep(data, [builder.sub(row_start, ir.Constant(_I64, r))])
            row = builder.load(builder.bitcast(ptr, vec.as_pointer()), align=4)
            recent = builder.bitcast(builder.icmp_signed(">=", row, splat), ir.IntType(lanes))
            bits = builder.or_(bits, builder.shl(builder.zext(recent, bits_t), ir.Constant(bits_t, dv * lanes)))
        # one mask for all rows, after packing: LLVM then merges row compares into wider vectors
        bits = builder.and_(bits, ir.Constant(bits_t, counted))
        ctpop = builder.module.declare_intrinsic("llvm.ctpop", [bits_t])
        return builder.zext(builder.call(ctpop, [bits]), _I64) if bits_t is _I32 else builder.call(ctpop, [bits])

    return sig, codegen
