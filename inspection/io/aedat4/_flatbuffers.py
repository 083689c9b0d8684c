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

import functools
import struct

import numba
import numpy as np

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_SCALARS: dict[str, struct.Struct] = {}  # scalar field formats, compiled once


class FlatbufferError(ValueError):
    """A flatbuffer whose offsets or sizes point outside the buffer.

    Parameters
    ----------
    reason : str
        What is wrong.
    position : int
        Byte position inside the buffer where the bad value was read.
    """

    def __init__(self, reason: str, position: int):
        self.reason = reason
        self.position = position
        super().__init__(f"{reason} (byte {position} of the flatbuffer)")


# reading ----------------------------------------------------------------------------
@functools.lru_cache(maxsize=64)
def _vtable_struct(fields: int) -> struct.Struct:
    return struct.Struct(f"<{fields}H")


def _need(buf, pos: int, size: int, what: str) -> None:
    if pos < 0 or pos + size > len(buf):
        raise FlatbufferError(f"{what} at {pos} (+{size} bytes) lies outside the {len(buf)}-byte buffer", max(pos, 0))


class Table:
    """One flatbuffer table: its position and the field offsets of its vtable.

    Parameters
    ----------
    buf : bytes-like
        The whole buffer.
    pos : int
        Position of the table (where its ``soffset`` to the vtable is stored).
    """

    __slots__ = ("buf", "pos", "size", "_fields")

    def __init__(self, buf, pos: int):
        _need(buf, pos, 4, "table")
        vt = pos - _I32.unpack_from(buf, pos)[0]
        _need(buf, vt, 4, "vtable")
        vlen, tlen = struct.unpack_from("<HH", buf, vt)
        if vlen < 4 or vlen % 2:
            raise FlatbufferError(f"vtable length {vlen} is invalid", vt)
        _need(buf, vt, vlen, "vtable")
        _need(buf, pos, tlen, "table body")
        self.buf = buf
        self.pos = pos
        self.size = tlen
        self._fields = _vtable_struct((vlen - 4) // 2).unpack_from(buf, vt + 4)
        for i, off in enumerate(self._fields):
            if off and off < 4:
                raise FlatbufferError(f"field {i} offset {off} overlaps the table's vtable offset", vt + 4 + 2 * i)

    def has(self, index: int) -> bool:
        """Whether field ``index`` is present (absent fields take the schema default)."""
        return index < len(self._fields) and self._fields[index] != 0

    def _field_pos(self, index: int, size: int) -> int | None:
        # Like flatbuffers' own verifier, a field must lie inside the buffer; some
        # writers record a table size that leaves out the last inline struct.
        if not self.has(index):
            return None
        p = self.pos + self._fields[index]
        _need(self.buf, p, size, f"field {index}")
        return p

    def scalar(self, index: int, fmt: str, default=0):
        """Value of scalar field ``index`` (``fmt`` is a :mod:`struct` code), or ``default``."""
        s = _SCALARS.get(fmt) or _SCALARS.setdefault(fmt, struct.Struct("<" + fmt))
        p = self._field_pos(index, s.size)
        return default if p is None else s.unpack_from(self.buf, p)[0]

    def _target(self, index: int, what: str) -> int | None:
        p = self._field_pos(index, 4)
        if p is None:
            return None
        target = p + _U32.unpack_from(self.buf, p)[0]
        _need(self.buf, target, 4, what)
        return target

    def vector(self, index: int, elem_size: int) -> tuple[int, int]:
        """``(start of the elements, count)`` of vector field ``index``; ``(0, 0)`` when absent."""
        v = self._target(index, "vector")
        if v is None:
            return 0, 0
        n = _U32.unpack_from(self.buf, v)[0]
        _need(self.buf, v + 4, n * elem_size, f"vector of {n} x {elem_size} bytes")
        return v + 4, n

    def string(self, index: int) -> bytes | None:
        """Bytes of string field ``index`` (without the trailing NUL), or None when absent."""
        start, n = self.vector(index, 1)
        if not start:
            return None
        return bytes(self.buf[start : start + n])

    def table(self, index: int) -> "Table | None":
        """Sub-table of field ``index``, or None when absent."""
        t = self._target(index, "sub-table")
        return None if t is None else Table(self.buf, t)


def root(buf, identifier: bytes | None = None, *, size_prefixed: bool = False) -> Table:
    """The root table of ``buf``, checking the size prefix and the 4-byte file identifier.

    Parameters
    ----------
    buf : bytes-like
        The buffer.
    identifier : bytes, optional
        Expected file identifier (e.g. ``b"EVTS"``).
    size_prefixed : bool
        Whether ``buf`` starts with the ``uint32`` length of the rest.
    """
    base = 0
    if size_prefixed:
        _need(buf, 0, 4, "size prefix")
        size = _U32.unpack_from(buf, 0)[0]
        if size + 4 > len(buf):
            raise FlatbufferError(f"size prefix says {size} bytes but only {len(buf) - 4} follow", 0)
        base = 4
    _need(buf, base, 8 if identifier else 4, "root offset")
    if identifier is not None and bytes(buf[base + 4 : base + 8]) != identifier:
        found = bytes(buf[base + 4 : base + 8])
        raise FlatbufferError(f"file identifier is {found!r}, expected {identifier!r}", base + 4)
    return Table(buf, base + _U32.unpack_from(buf, base)[0])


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
