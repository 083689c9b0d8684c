"""The AEDAT 4.0 packet types (dv-processing's flatbuffer schemas) as decoders and encoders.

Every decompressed packet is a size-prefixed flatbuffer whose 4-byte file
identifier names its type:

``EVTS`` EventPacket
    ``elements: [Event]`` with ``struct Event {int64 timestamp; int16 x; int16 y;
    bool polarity}`` — 16 bytes per event (3 bytes of padding).
``FRME`` Frame (one per packet)
    fields 0 timestamp, 1 timestampStartOfFrame, 2 timestampEndOfFrame,
    3 timestampStartOfExposure, 4 timestampEndOfExposure (int64 µs), 5 format
    (int8, OpenCV type code: 0 grey 8-bit, 16 BGR, 24 BGRA, +2 for 16-bit), 6 sizeX,
    7 sizeY, 8 positionX, 9 positionY (int16), 10 pixels ([uint8], row-major).
``IMUS`` IMUPacket
    ``elements: [IMU]``, a vector of *tables*: 0 timestamp (int64), 1 temperature,
    2-4 accelerometer x/y/z (g), 5-7 gyroscope x/y/z (deg/s), 8-10 magnetometer (float32).
``TRIG`` TriggerPacket
    ``elements: [Trigger]``, tables: 0 timestamp (int64), 1 type (int8).
``FTAB`` FileDataTable (at the end of the file)
    ``Table: [FileDataDefinition]``, tables: 0 ByteOffset (int64, where the packet's
    payload starts, past its 8-byte header), 1 PacketInfo
    (struct {int32 streamId; int32 size}), 2 NumElements, 3 TimestampStart,
    4 TimestampEnd (int64).
``IOHE`` IOHeader (the file header, not compressed)
    0 compression (int32), 1 dataTablePosition (int64, -1 when absent), 2 infoNode (string).
"""

from __future__ import annotations

import struct
import threading

import numba
import numpy as np

from ...aedat4_plain import (  # the numba-free decoders (re-exported)
    DATA_TABLE_FIELDS,
    IMU_FIELDS,
    TRIGGER_FIELDS,
    DecodedFrame,
    decode_frame,
    decode_header,
)
from ...numba_cache import drop_stale_cache
from . import _flatbuffers, _lz4frame
from ._flatbuffers import (
    _TABLE_ERRORS,
    FlatbufferError,
    Table,
    TableLayout,
    _root_vector,
    _table_fields,
    finish_prefixed,
    pad_to,
    prefixed_head,
    root_error,
    root_vector,
    vtable,
)

EVENT_SIZE = 16

# events ------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def unpack_events(words, t, x, y, p, k, width, height, last):
    """Split Event structs (two uint64 words each) into columns at ``[k, k + n)``.

    Word 0 is the timestamp; word 1 holds x (bits 0-15), y (16-31) and the
    polarity byte (32-39, any non-zero value is ON). The event model is checked
    after the split (time not going back from ``last``, the previous event's
    time, pixel inside ``width`` x ``height``; polarity is ±1 by construction).
    Returns ``(any rule broken, time of the last event)``.

    The split loop carries no state from one event to the next and indexes
    zero-based views, so it vectorises (no signed-index wrap-around checks);
    the checks then run over the columns while they are in cache (2.6x faster
    than one loop doing both).
    """
    n = words.shape[0] // 2
    if n == 0:
        return False, last
    tt = t[k : k + n]
    xx = x[k : k + n]
    yy = y[k : k + n]
    pp = p[k : k + n]
    for i in range(n):
        w = words[2 * i + 1]
        tt[i] = np.int64(words[2 * i])
        xx[i] = np.uint16(w & np.uint64(0xFFFF))
        yy[i] = np.uint16((w >> np.uint64(16)) & np.uint64(0xFFFF))
        pp[i] = np.int8(2) * np.int8(((w >> np.uint64(32)) & np.uint64(0xFF)) != 0) - np.int8(1)
    bad = tt[0] < last
    for i in range(1, n):
        bad |= tt[i] < tt[i - 1]
    for i in range(n):
        bad |= (xx[i] >= width) | (yy[i] >= height)
    return bad, tt[n - 1]


_EVTS = struct.unpack("<I", b"EVTS")[0]


@numba.njit(cache=True, nogil=True)
def unpack_event_packet(buf, done, t, x, y, p, k, width, height, last):
    """Locate the events of an EVTS packet and unpack events ``done``.. into the columns from ``k`` on.

    As many events as fit (``t.shape[0] - k``) are unpacked, with the checks of
    :func:`unpack_events`. Returns ``(code, where, n, m, bad, last)``: a
    :data:`~evsort.inspection.io.aedat4._flatbuffers` root error code (0 = fine)
    and the byte where it was found, the packet's event count, the events
    unpacked now, whether a rule was broken, and the last event's time.
    """
    code, start, n = _root_vector(buf, _EVTS, EVENT_SIZE)
    if code:
        return code, start, 0, 0, False, last
    m = min(n - done, t.shape[0] - k)
    if m <= 0:
        return 0, 0, n, 0, False, last
    words = buf[start + EVENT_SIZE * done : start + EVENT_SIZE * (done + m)].view(np.uint64)
    bad, last = unpack_events(words, t, x, y, p, k, width, height, last)
    return 0, 0, n, m, bad, last


@numba.njit(cache=True, nogil=True)
def pack_events(t, x, y, p, words):
    """Write events as Event structs (two uint64 words each) into ``words``."""
    for i in range(t.shape[0]):
        words[2 * i] = np.uint64(t[i])
        words[2 * i + 1] = (
            np.uint64(x[i]) | (np.uint64(y[i]) << np.uint64(16)) | (np.uint64(1 if p[i] > 0 else 0) << np.uint64(32))
        )


_EVENT_VTABLE = vtable(8, [4])


def encode_events(t: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray) -> bytearray:
    """An EVTS packet (uncompressed, size-prefixed) holding the given events."""
    n = t.shape[0]
    head, vt_pos = prefixed_head(b"EVTS", _EVENT_VTABLE)
    table = len(head)  # 24
    vec = table + 12  # length word, so that the 8-byte structs start 8-aligned
    buf = bytearray(vec + 4 + EVENT_SIZE * n)
    buf[: len(head)] = head
    struct.pack_into("<iII", buf, table, table - vt_pos, vec - (table + 4), 0)
    struct.pack_into("<I", buf, vec, n)
    words = np.frombuffer(buf, dtype="<u8", count=2 * n, offset=vec + 4)
    pack_events(t, x, y, p, words)
    return finish_prefixed(buf)


# frames ------------------------------------------------------------------------------

def frame_code(image: np.ndarray) -> int:
    """OpenCV type code for an image array; ValueError for what AEDAT4 cannot store."""
    if image.dtype == np.uint8:
        depth = 0
    elif image.dtype == np.uint16:
        depth = 2
    else:
        raise ValueError(f"AEDAT4 frames are 8- or 16-bit unsigned; got {image.dtype}")
    if image.ndim == 2:
        channels = 1
    elif image.ndim == 3 and image.shape[2] in (1, 3, 4):
        channels = image.shape[2]
    else:
        raise ValueError(f"AEDAT4 frames are grey (h, w) or BGR/BGRA (h, w, 3|4); got shape {image.shape}")
    return depth + ((channels - 1) << 3)


# table rel. offsets: 0 soffset, 4 pixels uoffset, 8..48 the five timestamps, 48 sizeX,
# 50 sizeY, 52 positionX, 54 positionY, 56 format; 64 bytes
_FRAME_TABLE = 64
_FRAME_VTABLE = vtable(_FRAME_TABLE, [8, 16, 24, 32, 40, 56, 48, 50, 52, 54, 4])


def encode_frame(image: np.ndarray, t: int, exposure_us: int, position=(0, 0)) -> bytearray:
    """A FRME packet: exposure from ``t`` to ``t + exposure_us``, centre timestamp in between."""
    code = frame_code(image)
    sy, sx = image.shape[:2]
    if max(sx, sy) > 32767:
        raise ValueError(f"frame of {sx}x{sy} pixels is too large for AEDAT4 (int16 sizes)")
    px = np.ascontiguousarray(image, dtype=image.dtype.newbyteorder("<")).reshape(-1).view(np.uint8)
    head, vt_pos = prefixed_head(b"FRME", _FRAME_VTABLE)
    table = len(head)
    vec = table + _FRAME_TABLE
    buf = bytearray(vec + 4 + px.shape[0])
    buf[: len(head)] = head
    soe, eoe = int(t), int(t) + int(exposure_us)
    struct.pack_into(
        "<iIqqqqqhhhhb",
        buf,
        table,
        table - vt_pos,
        vec - (table + 4),
        (soe + eoe) // 2,
        soe,
        eoe,
        soe,
        eoe,
        sx,
        sy,
        int(position[0]),
        int(position[1]),
        code,
    )
    struct.pack_into("<I", buf, vec, px.shape[0])
    buf[vec + 4 :] = px.tobytes()
    return finish_prefixed(buf)


# vectors of tables (IMU, triggers, file data table) -------------------------------------
# packed rows: t @0, temperature @8, accelerometer @12, gyroscope @24, magnetometer @36
_IMU_LAYOUT = TableLayout(IMU_FIELDS)
_TRIGGER_LAYOUT = TableLayout(TRIGGER_FIELDS)
_DATA_TABLE_LAYOUT = TableLayout(DATA_TABLE_FIELDS)


def _element_vector(buf, identifier: bytes) -> tuple[int, int]:
    return root_vector(buf, identifier, 4)


def decode_imu(buf) -> dict[str, np.ndarray]:
    """Columns of an IMUS packet: ``t``, ``temperature``, ``accel`` (n, 3), ``gyro`` (n, 3),
    and ``magnetometer`` (n, 3) when any sample has one (views into one packed array)."""
    rows, present = _IMU_LAYOUT.decode(buf, *_element_vector(buf, b"IMUS"))
    out = {
        "t": rows[:, 0:8].view("<i8").reshape(-1),
        "temperature": rows[:, 8:12].view("<f4").reshape(-1),
        "accel": rows[:, 12:24].view("<f4"),
        "gyro": rows[:, 24:36].view("<f4"),
    }
    if present[:, 8:11].any():
        out["magnetometer"] = rows[:, 36:48].view("<f4")
    return out


def decode_triggers(buf) -> dict[str, np.ndarray]:
    """Columns of a TRIG packet: ``t`` and ``kind`` (dv's TriggerType code)."""
    rows, _ = _TRIGGER_LAYOUT.decode(buf, *_element_vector(buf, b"TRIG"))
    return {"t": rows[:, 0:8].view("<i8").reshape(-1), "kind": rows[:, 8].view("i1")}


_FTAB = struct.unpack("<I", b"FTAB")[0]
_FTAB_INDEX = _DATA_TABLE_LAYOUT.index
_FTAB_SIZE = _DATA_TABLE_LAYOUT.size
_FTAB_COLUMN = _DATA_TABLE_LAYOUT.column
_FTAB_ROW = _DATA_TABLE_LAYOUT.row_size
#: the four above as the kernels take them
_FTAB_FIELDS = (_FTAB_INDEX, _FTAB_SIZE, _FTAB_COLUMN, _FTAB_ROW)


@numba.njit(cache=True, nogil=True)
def _row_int(row, at, size):
    v = np.int64(0)
    for b in range(size):
        v |= np.int64(row[at + b]) << (8 * b)
    if size == 4 and v >= np.int64(1) << 31:
        v -= np.int64(1) << 32
    return v


@numba.njit(cache=True, nogil=True)
def _table_totals(buf, ids, first, last, table):
    # ``table``: the packet-table element's field offsets and row size (_FTAB_FIELDS)
    index, size, column, row_size = table
    m = ids.shape[0]
    packets = np.zeros(m, np.int64)
    elements = np.zeros(m, np.int64)
    t0 = np.full(m, np.iinfo(np.int64).max, np.int64)
    t1 = np.full(m, np.iinfo(np.int64).min, np.int64)
    all_n = np.ones(m, np.bool_)
    all_t = np.ones(m, np.bool_)
    code, start, count = _root_vector(buf, _FTAB, 4)
    if code:
        return code, start, False, packets, elements, t0, t1, all_n, all_t
    rows = np.zeros((count, row_size), np.uint8)
    present = np.zeros((count, index.shape[0]), np.bool_)
    code, where = _table_fields(buf, start, count, index, size, column, rows, present)
    if code:
        return 100 + code, where, False, packets, elements, t0, t1, all_n, all_t
    for i in range(count):
        r = rows[i]
        off = _row_int(r, column[0], size[0])
        sid = _row_int(r, column[1], size[1])
        if off < first or off > last:
            return 0, 0, False, packets, elements, t0, t1, all_n, all_t
        j = np.searchsorted(ids, sid)
        if j == m or ids[j] != sid:
            return 0, 0, False, packets, elements, t0, t1, all_n, all_t
        packets[j] += 1
        elements[j] += _row_int(r, column[2], size[2])
        all_n[j] &= present[i, 2]
        all_t[j] &= present[i, 3] & present[i, 4]
        t0[j] = min(t0[j], _row_int(r, column[3], size[3]))
        t1[j] = max(t1[j], _row_int(r, column[4], size[4]))
    return 0, 0, True, packets, elements, t0, t1, all_n, all_t


@numba.njit(cache=True, nogil=True)
def _table_rows(buf, index, size, column, row_size):
    code, start, count = _root_vector(buf, _FTAB, 4)
    out = np.zeros((max(count, 0), 3), np.int64)
    if code:
        return code, start, out[:0]
    rows = np.zeros((count, row_size), np.uint8)
    present = np.zeros((count, index.shape[0]), np.bool_)
    code, where = _table_fields(buf, start, count, index, size, column, rows, present)
    if code:
        return 100 + code, where, out[:0]
    for i in range(count):
        r = rows[i]
        out[i, 0] = _row_int(r, column[0], size[0])
        out[i, 1] = _row_int(r, column[1], size[1])
        # a packet without a start time cannot be a seek point
        out[i, 2] = _row_int(r, column[3], size[3]) if present[i, 3] else np.iinfo(np.int64).min
    return 0, 0, out


def data_table_rows(buf) -> np.ndarray:
    """``(n, 3)`` int64 ``[byte offset of the payload, stream id, start time or int64 min]`` of the FTAB entries.

    Raises :class:`FlatbufferError` for a malformed table (as :func:`data_table_totals`).
    """
    u8 = np.frombuffer(buf, np.uint8)
    code, where, rows = _table_rows(u8, _FTAB_INDEX, _FTAB_SIZE, _FTAB_COLUMN, _FTAB_ROW)
    if code >= 100:
        raise FlatbufferError(f"{_TABLE_ERRORS[code - 100]} lies outside the {len(buf)}-byte buffer", int(where))
    if code:
        raise root_error(buf, b"FTAB", code, where)
    return rows


def data_table_totals(buf, ids: np.ndarray, first: int, last: int):
    """Per declared stream (sorted ``ids``), in one pass over the FTAB packet: its entries' fields, summed.

    Returns ``(ok, packets, elements, t_start, t_end, all have elements, all have
    times)``; ``ok`` is False when an entry points outside ``[first, last]`` or
    names an undeclared stream. A malformed table raises :class:`FlatbufferError`
    (the errors of :class:`TableLayout`'s decoding). Decoding the table to columns
    first and summing them in numpy cost ~130 µs a file cold, more than
    dv-processing's whole open.
    """
    u8 = np.frombuffer(buf, np.uint8)
    code, where, *rest = _table_totals(u8, ids, first, last, _FTAB_FIELDS)
    if code >= 100:
        raise FlatbufferError(f"{_TABLE_ERRORS[code - 100]} lies outside the {len(buf)}-byte buffer", int(where))
    if code:
        raise root_error(buf, b"FTAB", code, where)
    return tuple(rest)


@numba.njit(cache=True, nogil=True)
def _lz4_table_totals(decoder, src, scratch, ids, first, last, table):
    # ``decoder``: FrameDecoder.kernel_fields(); ``table`` as in _table_totals
    fn, ctx, sizes, opts = decoder
    outcome, m, _ = _lz4frame.frame_into(fn, ctx, src, scratch, sizes, opts)
    if outcome != _lz4frame.FRAME_OK:
        z = np.zeros(0, np.int64)
        b = np.zeros(0, np.bool_)
        return -1, np.int64(outcome), False, z, z, z, z, b, b
    return _table_totals(scratch[:m], ids, first, last, table)


#: decompressed bytes of a data table that :func:`lz4_data_table_totals` takes (~28 per packet)
_TABLE_SCRATCH_BYTES = 256 << 10
_scratch = threading.local()


def lz4_data_table_totals(raw, ids: np.ndarray, first: int, last: int):
    """:func:`data_table_totals` of an LZ4-compressed table, decompressed and summed in one kernel call.

    Returns None when that does not go cleanly — a frame that does not decompress
    or outgrows the scratch buffer, a malformed table — and the caller goes the
    checked way (:class:`._codec.Decompressor`, then :func:`data_table_totals`),
    which says what is wrong. Needs :func:`._lz4frame.available`.
    """
    dec = _lz4frame.thread_decoder()
    scratch = getattr(_scratch, "buf", None)
    if scratch is None:
        scratch = _scratch.buf = np.empty(_TABLE_SCRATCH_BYTES, np.uint8)
    code, where, *rest = _lz4_table_totals(dec.kernel_fields(), np.frombuffer(raw, np.uint8), scratch, ids, first,
                                           last, _FTAB_FIELDS)
    if code == -1:
        dec.renew()  # a failed frame leaves the context mid-way
    return None if code else tuple(rest)


def _encode_table_vector(identifier: bytes, elem_vtable: bytes, elems: np.ndarray) -> bytearray:
    """A size-prefixed buffer whose root table's field 0 is a vector of tables.

    ``elems`` is a structured array laid out exactly like one element table
    (field ``soff`` at 0, itemsize a multiple of 8); the tables share one vtable.
    """
    n = elems.shape[0]
    size = elems.dtype.itemsize
    head, vt_pos = prefixed_head(identifier, _EVENT_VTABLE)
    table = len(head)
    vec = table + 8
    slots = vec + 4 + 4 * np.arange(n, dtype=np.int64)
    q = vec + 4 + 4 * n
    t0 = q + len(elem_vtable)
    t0 += pad_to(t0, 8)
    tables = t0 + size * np.arange(n, dtype=np.int64)
    buf = bytearray(t0 + size * n)
    buf[: len(head)] = head
    struct.pack_into("<iII", buf, table, table - vt_pos, vec - (table + 4), n)
    buf[vec + 4 : q] = (tables - slots).astype("<u4").tobytes()
    buf[q : q + len(elem_vtable)] = elem_vtable
    elems = elems.copy()
    elems["soff"] = tables - q
    buf[t0:] = elems.tobytes()
    return finish_prefixed(buf)


# IMU table: 0 soffset, 4 temperature, 8 timestamp, 16.. accel x/y/z, gyro x/y/z; 40 bytes
_IMU_DTYPE = np.dtype(
    {
        "names": ["soff", "temperature", "t", "ax", "ay", "az", "gx", "gy", "gz"],
        "formats": ["<i4", "<f4", "<i8", "<f4", "<f4", "<f4", "<f4", "<f4", "<f4"],
        "offsets": [0, 4, 8, 16, 20, 24, 28, 32, 36],
        "itemsize": 40,
    }
)
_IMU_VTABLE = vtable(40, [8, 4, 16, 20, 24, 28, 32, 36])


def encode_imu(t, accel, gyro, temperature=None) -> bytearray:
    """An IMUS packet of the given samples (no magnetometer)."""
    n = len(t)
    e = np.zeros(n, dtype=_IMU_DTYPE)
    e["t"] = t
    if temperature is not None:
        e["temperature"] = temperature
    accel = np.asarray(accel, dtype=np.float32).reshape(-1, 3)
    gyro = np.asarray(gyro, dtype=np.float32).reshape(-1, 3)
    for i, c in enumerate("xyz"):
        e["a" + c] = accel[:, i]
        e["g" + c] = gyro[:, i]
    return _encode_table_vector(b"IMUS", _IMU_VTABLE, e)


# Trigger table: 0 soffset, 4 type, 8 timestamp; 16 bytes
_TRIGGER_DTYPE = np.dtype(
    {"names": ["soff", "kind", "t"], "formats": ["<i4", "i1", "<i8"], "offsets": [0, 4, 8], "itemsize": 16}
)
_TRIGGER_VTABLE = vtable(16, [8, 4])


def encode_triggers(t, kind) -> bytearray:
    """A TRIG packet."""
    e = np.zeros(len(t), dtype=_TRIGGER_DTYPE)
    e["t"] = t
    e["kind"] = kind
    return _encode_table_vector(b"TRIG", _TRIGGER_VTABLE, e)


# FileDataDefinition: 0 soffset, 4 PacketInfo {streamId, size}, 16 ByteOffset,
# 24 NumElements, 32 TimestampStart, 40 TimestampEnd; 48 bytes
DATA_TABLE_DTYPE = np.dtype(
    {
        "names": ["soff", "stream_id", "size", "byte_offset", "num_elements", "t_start", "t_end"],
        "formats": ["<i4", "<i4", "<i4", "<i8", "<i8", "<i8", "<i8"],
        "offsets": [0, 4, 8, 16, 24, 32, 40],
        "itemsize": 48,
    }
)
_DATA_TABLE_VTABLE = vtable(48, [16, 4, 24, 32, 40])


def encode_data_table(entries: np.ndarray) -> bytearray:
    """The FTAB buffer for entries of :data:`DATA_TABLE_DTYPE`."""
    return _encode_table_vector(b"FTAB", _DATA_TABLE_VTABLE, entries)


# IOHeader --------------------------------------------------------------------------------
# Laid out like a size-prefixed buffer: the file's int32 header length is the prefix.
# table at 24: 0 soffset, 4 compression, 8 dataTablePosition, 16 infoNode uoffset.
_HEADER_VTABLE = vtable(24, [4, 8, 16])
#: byte position of dataTablePosition inside the header buffer (prefix included)
HEADER_TABLE_POSITION_AT = 24 + 8


def encode_header(
    compression: int, data_table_position: int, info_node: str, total_size: int | None = None
) -> bytearray:
    """The header buffer (length prefix included), zero-padded to ``total_size`` when given."""
    text = info_node.encode("utf-8")
    head, vt_pos = prefixed_head(b"IOHE", _HEADER_VTABLE)
    table = len(head)
    s = table + 24
    buf = bytearray(s + 4 + len(text) + 1)
    buf[: len(head)] = head
    struct.pack_into("<iiqI", buf, table, table - vt_pos, compression, data_table_position, s - (table + 16))
    struct.pack_into("<I", buf, s, len(text))
    buf[s + 4 : s + 4 + len(text)] = text
    buf = finish_prefixed(buf)
    if total_size is not None:
        if len(buf) > total_size:
            raise ValueError("header does not fit its reserved space")
        buf += bytes(total_size - len(buf))
        struct.pack_into("<I", buf, 0, total_size - 4)
    return buf


__all__ = [
    "DATA_TABLE_DTYPE",
    "DecodedFrame",
    "Table",
    "data_table_rows",
    "data_table_totals",
    "decode_frame",
    "decode_header",
    "decode_imu",
    "decode_triggers",
    "encode_data_table",
    "encode_events",
    "encode_frame",
    "encode_header",
    "encode_imu",
    "encode_triggers",
    "unpack_event_packet",
    "unpack_events",
]


# these kernels embed kernels of other files (see drop_stale_cache)
drop_stale_cache([unpack_event_packet, _table_totals], [_flatbuffers.__file__])
drop_stale_cache([_lz4_table_totals], [_flatbuffers.__file__, _lz4frame.__file__])
