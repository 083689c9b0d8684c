"""Checked reading and fixed-layout writing of the few flatbuffers AEDAT 4.0 uses.

Reading never trusts an offset: every position is bounds-checked against the
buffer and a violation raises :class:`FlatbufferError` with the byte position
(inside the buffer) where it was found, so the caller can name the packet.
Vectors of tables (IMU samples, triggers, the file data table) are decoded
column-wise with numpy gathers instead of a Python loop per element.

Writing lays buffers out front to back with fixed, aligned layouts (every
scalar aligned to its size relative to the buffer start, the total a multiple
of 8); children always come after their parent so every ``uoffset`` points
forward, as the flatbuffers rules require.
"""

from __future__ import annotations

import struct

import numba
import numpy as np

from ...aedat4_plain import FlatbufferError, Table, root  # noqa: F401  (the numba-free reading, re-exported)

_U32 = struct.Struct("<I")


# reading ----------------------------------------------------------------------------
@numba.njit(cache=True, nogil=True)
def _u16(b, p):
    return np.int64(b[p]) | (np.int64(b[p + 1]) << 8)


@numba.njit(cache=True, nogil=True)
def _u32(b, p):
    return _u16(b, p) | (_u16(b, p + 2) << 16)


@numba.njit(cache=True, nogil=True)
def _table_fields(buf, start, count, index, size, column, out, present):
    """Copy fields ``index`` (``size`` bytes each) of ``count`` tables into row bytes of ``out``.

    Returns ``(0, 0)`` on success, else ``(code, position)``: 1 offset, 2 table,
    3 vtable, 4 field outside the buffer.
    """
    n = buf.shape[0]
    for i in range(count):
        slot = start + 4 * i
        if slot + 4 > n:
            return 1, slot
        tpos = slot + _u32(buf, slot)
        if tpos + 4 > n:
            return 2, slot
        soff = _u32(buf, tpos)
        if soff >= 1 << 31:
            soff -= 1 << 32
        vt = tpos - soff
        if vt < 0 or vt + 4 > n:
            return 3, tpos
        vlen = _u16(buf, vt)
        if vt + vlen > n:
            return 3, vt
        for j in range(index.shape[0]):
            e = 4 + 2 * index[j]
            present[i, j] = False
            if e + 2 > vlen:
                continue
            off = _u16(buf, vt + e)
            if off == 0:
                continue
            if off < 4 or tpos + off + size[j] > n:
                return 4, tpos
            for b in range(size[j]):
                out[i, column[j] + b] = buf[tpos + off + b]
            present[i, j] = True
    return 0, 0


@numba.njit(cache=True, nogil=True)
def _root_vector(buf, ident, elem_size):
    """Locate field 0 (a vector) of the root table of a size-prefixed buffer.

    Returns ``(code, a, b)``: code 0 with ``a`` = start of the elements and ``b`` =
    their count (both 0 when the field is absent); otherwise an error code
    (see :data:`_ROOT_ERRORS`) with ``a`` = the byte position of the bad value.
    """
    n = buf.shape[0]
    if n < 12:
        return 1, 0, 0
    if _u32(buf, 0) + 4 > n:
        return 2, 0, 0
    if _u32(buf, 8) != ident:
        return 3, 8, 0
    tpos = 4 + _u32(buf, 4)
    if tpos + 4 > n:
        return 4, 4, 0
    soff = _u32(buf, tpos)
    if soff >= 1 << 31:
        soff -= 1 << 32
    vt = tpos - soff
    if vt < 0 or vt + 4 > n:
        return 5, tpos, 0
    vlen = _u16(buf, vt)
    if vlen < 4 or vlen % 2 or vt + vlen > n or tpos + _u16(buf, vt + 2) > n:
        return 5, vt, 0
    if vlen < 6:
        return 0, 0, 0
    off = _u16(buf, vt + 4)
    if off == 0:
        return 0, 0, 0
    fpos = tpos + off
    if off < 4 or fpos + 4 > n:
        return 6, vt + 4, 0
    v = fpos + _u32(buf, fpos)
    if v + 4 > n:
        return 7, fpos, 0
    count = _u32(buf, v)
    if v + 4 + count * elem_size > n:
        return 8, v, 0
    return 0, v + 4, count


_ROOT_ERRORS = {
    1: "buffer is shorter than a flatbuffer header",
    2: "size prefix is larger than the buffer",
    3: "file identifier does not match the stream type",
    4: "root table offset lies outside the buffer",
    5: "root table's vtable lies outside the buffer",
    6: "offset of the element vector lies outside the buffer",
    7: "element vector lies outside the buffer",
    8: "element vector runs past the end of the buffer",
}


def root_error(buf, identifier: bytes, code: int, where: int) -> FlatbufferError:
    """The error for a non-zero code of :func:`_root_vector`."""
    if code == 3:
        return FlatbufferError(f"file identifier is {bytes(buf[8:12])!r}, expected {identifier!r}", 8)
    return FlatbufferError(_ROOT_ERRORS[code], int(where))


def root_vector(buf, identifier: bytes, elem_size: int) -> tuple[int, int]:
    """``(start, count)`` of the vector in field 0 of the root table of a size-prefixed buffer.

    A fast path for the packet types whose root table is just ``elements: [T]``.
    """
    u8 = np.frombuffer(buf, np.uint8)
    code, a, b = _root_vector(u8, _U32.unpack(identifier)[0], elem_size)
    if code:
        raise root_error(buf, identifier, code, a)
    return int(a), int(b)


_TABLE_ERRORS = {
    1: "offset to an element table",
    2: "element table",
    3: "vtable of an element table",
    4: "field of an element table",
}


class TableLayout:
    """How to decode chosen fields of a vector of tables into packed rows.

    Parameters
    ----------
    fields : dict
        Column name -> ``(field index, numpy dtype string)``. Columns are packed
        in this order, without padding, into rows of :attr:`row_size` bytes.
    """

    def __init__(self, fields: dict[str, tuple[int, str]]):
        self.names = list(fields)
        dtypes = [np.dtype(fields[k][1]) for k in self.names]
        self.index = np.array([fields[k][0] for k in self.names], np.int64)
        self.size = np.array([d.itemsize for d in dtypes], np.int64)
        self.column = np.concatenate([[0], np.cumsum(self.size)[:-1]]).astype(np.int64)
        self.row_size = int(self.size.sum())
        self.dtype = np.dtype(
            {"names": self.names, "formats": dtypes, "offsets": self.column.tolist(), "itemsize": self.row_size}
        )

    def decode(self, buf, start: int, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Rows (``(count, row_size)`` uint8, 0 where a field is absent) and presence ``(count, fields)``.

        ``start, count`` come from :meth:`Table.vector` with element size 4.
        """
        out = np.zeros((count, self.row_size), np.uint8)
        present = np.zeros((count, self.index.shape[0]), np.bool_)
        code, pos = _table_fields(
            np.frombuffer(buf, np.uint8), start, count, self.index, self.size, self.column, out, present
        )
        if code:
            raise FlatbufferError(f"{_TABLE_ERRORS[code]} lies outside the {len(buf)}-byte buffer", int(pos))
        return out, present



# writing ----------------------------------------------------------------------------
def vtable(table_size: int, field_offsets: list[int]) -> bytes:
    """A vtable: its own length, the table's length, then each field's offset (0 = absent)."""
    return struct.pack(f"<HH{len(field_offsets)}H", 4 + 2 * len(field_offsets), table_size, *field_offsets)


def pad_to(n: int, align: int) -> int:
    """Bytes needed after position ``n`` to reach a multiple of ``align``."""
    return (-n) % align


def prefixed_head(identifier: bytes, vtable_bytes: bytes, align: int = 8) -> tuple[bytearray, int]:
    """Start a size-prefixed buffer: size placeholder, root offset, identifier, vtable.

    Returns the bytes so far (padded so that the root table can start aligned to
    ``align``) and the position of the vtable; the root table starts at ``len(result)``.
    """
    head = bytearray(12)
    head[8:12] = identifier
    vt_pos = len(head)
    head += vtable_bytes
    head += bytes(pad_to(len(head), align))
    _U32.pack_into(head, 4, len(head) - 4)
    return head, vt_pos


def finish_prefixed(buf: bytearray) -> bytearray:
    """Pad ``buf`` to a multiple of 8 and fill in its size prefix."""
    buf += bytes(pad_to(len(buf), 8))
    _U32.pack_into(buf, 0, len(buf) - 4)
    return buf
