"""``evsort info`` of an AEDAT 4.0 file without numba: header, data table and packets read with numpy.

Describing a small recording costs far less than starting numba (``import numba`` alone is
~0.6 s of the ~2 s that ``evsort info`` took on the 3.4 MB demo). Everything ``info`` prints is
decodable without a kernel: the header and its infoNode, the data table's counts, and per
packet the event vector (16-byte structs viewed as numpy columns: time, x, y, polarity), a
frame's table, the length of an IMU or trigger vector.

:func:`summarize` gives what the compiled reader followed by
:class:`~evsort.inspection.recording_stats.RecordingStats` gives, on every file it accepts.
It accepts only clean files: anything the compiled reader would report or repair (a bad
header, a packet that does not decompress or whose flatbuffer points outside it, an event
whose time goes back or whose pixel lies off the sensor, a truncated or unreadable data
table) makes it return None, and the caller reads the file the compiled way, which says
what is wrong. The checks mirror the reader's kernels (``_root_vector``, ``_table_fields``,
``unpack_events``) so that nothing the reader rejects is accepted here.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .aedat4_plain import (
    COMPRESSION_NAMES,
    DATA_TABLE_FIELDS,
    IMU_FIELDS,
    KNOWN_TYPES,
    TRIGGER_FIELDS,
    CodecError,
    FlatbufferError,
    StreamDecl,
    chosen_streams,
    decode_frame,
    decode_header,
    decompress_lz4_python,
    decompress_zstd,
    info_rows_by_etree,
    stream_metadata,
    streams_from_rows,
    totals_by_stream,
)
from .stats_summary import DEFAULT_BINS_US, StatsSummary

MAGIC = b"#!AER-DAT4.0\r\n"
#: as the compiled reader: headers longer than this are corrupt, data tables longer are not read up front
_MAX_HEADER = 64 << 20
_MAX_TABLE = 16 << 20
_PACKET_HEADER = struct.Struct("<ii")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
#: dv's Event struct: int64 timestamp, int16 x, int16 y, bool polarity, 3 bytes of padding
_EVENT = np.dtype({"names": ["t", "x", "y", "p"], "formats": ["<i8", "<u2", "<u2", "u1"],
                   "offsets": [0, 8, 10, 12], "itemsize": 16})
_IDENT = {kind: kind.encode() for kind in KNOWN_TYPES}


@dataclass
class PlainInfo:
    """What a reader's ``info`` holds, for :func:`evsort.app.cli.info.describe`."""

    format: str
    streams: list[str]
    metadata: dict
    event_count: int | None


@dataclass
class Aedat4Summary:
    """A described AEDAT4 file: reader-like attributes (``format``, ``width``, ``height``, ``info``,
    ``repaired``) and the statistics of its events."""

    width: int
    height: int
    info: PlainInfo
    stats: StatsSummary
    format: str = "aedat4"
    repaired: dict = field(default_factory=dict)


class _Declined(Exception):
    """The file is not clean; the compiled reader reads it (and reports what is wrong)."""


def summarize(path: str | os.PathLike, bins_us=DEFAULT_BINS_US) -> Aedat4Summary | None:
    """The description of a clean AEDAT4 file, or None (then read it with the compiled reader).

    Raises
    ------
    OSError
        The file cannot be opened or read.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            return _summarize(f, os.fstat(f.fileno()).st_size, sorted({int(b) for b in bins_us}))
    except (_Declined, FlatbufferError, CodecError, ValueError, struct.error):
        return None


def _summarize(f, size: int, bins: list[int]) -> Aedat4Summary:
    head = f.read(len(MAGIC) + 4)
    if len(head) < len(MAGIC) + 4 or not head.startswith(MAGIC):
        raise _Declined
    (n,) = _I32.unpack_from(head, len(MAGIC))
    if n < 8 or n > _MAX_HEADER:
        raise _Declined
    body = f.read(n)
    if len(body) < n:
        raise _Declined
    code, table_pos, xml = decode_header(body)
    if code not in COMPRESSION_NAMES:
        raise _Declined
    streams = _streams(xml)
    chosen = chosen_streams(streams)
    size_from = chosen.get("EVTS") or chosen.get("FRME")
    if size_from is None or not size_from.width or not size_from.height or size_from.width < 0 \
            or size_from.height < 0:
        raise _Declined
    data_start = len(MAGIC) + 4 + n
    has_table = data_start <= table_pos <= size
    data_end = table_pos if has_table else size
    has_table = has_table and table_pos < size
    if table_pos > size:
        raise _Declined  # the reader reports the missing table after the last packet
    decompress = _decompressor(code)
    note, totals = "absent", None
    if has_table:
        if size - table_pos > _MAX_TABLE:
            raise _Declined
        f.seek(table_pos)
        table = decompress(f.read(size - table_pos))
        ids = np.array(sorted(s.id for s in streams), np.int64)
        sums = _table_sums(np.frombuffer(table, np.uint8), ids, data_start + 8, data_end)
        note, totals = ("present", totals_by_stream(ids, *sums)) if sums is not None else (
            "inconsistent with the packets (ignored)", None)
    meta, count, _ = stream_metadata(streams, chosen, code, note, totals)
    stats = _count_packets(f, data_start, data_end, {s.id: s.type for s in chosen.values()},
                           {s.id for s in streams}, decompress, size_from, bins)
    info = PlainInfo("aedat4", [KNOWN_TYPES[k] for k in ("EVTS", "FRME", "IMUS", "TRIG") if k in chosen], meta,
                     count)
    return Aedat4Summary(size_from.width, size_from.height, info, stats)


def _streams(xml: bytes) -> list[StreamDecl]:
    return streams_from_rows(info_rows_by_etree(xml.rstrip(b"\0")))


def _decompressor(code: int):
    if code == 0:
        return lambda data: data
    if code in (1, 2):
        return decompress_lz4_python
    return decompress_zstd


# flatbuffers, checked as the reader's kernels check them -----------------------------------------
def _root_vector(buf, ident: bytes, elem_size: int) -> tuple[int, int]:
    """``(start, count)`` of field 0 of a size-prefixed root table (``(0, 0)``: absent); declines when bad."""
    n = len(buf)
    if n < 12 or _U32.unpack_from(buf, 0)[0] + 4 > n or bytes(buf[8:12]) != ident:
        raise _Declined
    tpos = 4 + _U32.unpack_from(buf, 4)[0]
    if tpos + 4 > n:
        raise _Declined
    vt = tpos - _I32.unpack_from(buf, tpos)[0]
    if vt < 0 or vt + 4 > n:
        raise _Declined
    vlen, tlen = struct.unpack_from("<HH", buf, vt)
    if vlen < 4 or vlen % 2 or vt + vlen > n or tpos + tlen > n:
        raise _Declined
    if vlen < 6:
        return 0, 0
    (off,) = _U16.unpack_from(buf, vt + 4)
    if off == 0:
        return 0, 0
    fpos = tpos + off
    if off < 4 or fpos + 4 > n:
        raise _Declined
    v = fpos + _U32.unpack_from(buf, fpos)[0]
    if v + 4 > n:
        raise _Declined
    (count,) = _U32.unpack_from(buf, v)
    if v + 4 + count * elem_size > n:
        raise _Declined
    return v + 4, count


def _le(u8: np.ndarray, pos: np.ndarray, nbytes: int) -> np.ndarray:
    """Little-endian unsigned integers of ``nbytes`` at each of ``pos`` (int64; uint64 bits for 8 bytes)."""
    v = np.zeros(pos.shape, np.uint64)
    for b in range(nbytes):
        v |= u8[pos + b].astype(np.uint64) << np.uint64(8 * b)
    return v.view(np.int64)


def _table_fields(u8: np.ndarray, start: int, count: int, fields: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per field of ``fields`` (name -> (index, dtype)) of a vector of ``count`` tables: (values, present)."""
    n = u8.shape[0]
    slot = start + 4 * np.arange(count, dtype=np.int64)
    tpos = slot + _le(u8, slot, 4)
    if np.any(tpos + 4 > n):
        raise _Declined
    soff = _le(u8, tpos, 4)
    vt = tpos - np.where(soff >= 1 << 31, soff - (1 << 32), soff)
    if np.any((vt < 0) | (vt + 4 > n)):
        raise _Declined
    vlen = _le(u8, vt, 2)
    if np.any(vt + vlen > n):
        raise _Declined
    out = {}
    for name, (index, dtype) in fields.items():
        e = 4 + 2 * index
        present = e + 2 <= vlen
        off = np.where(present, _le(u8, np.where(present, vt + e, 0), 2), 0)
        present &= off != 0
        size = np.dtype(dtype).itemsize
        if np.any(present & ((off < 4) | (tpos + off + size > n))):
            raise _Declined
        raw = _le(u8, np.where(present, tpos + off, 0), size)
        if size == 4 and np.dtype(dtype).kind == "i":
            raw = np.where(raw >= 1 << 31, raw - (1 << 32), raw)
        out[name] = (np.where(present, raw, 0), present)
    return out


def _table_sums(u8: np.ndarray, ids: np.ndarray, first: int, last: int):
    """Per declared stream of the data table: packets, elements, first and last time, and whether every entry
    had them; None when an entry points outside ``[first, last]`` or names an undeclared stream."""
    start, count = _root_vector(u8, b"FTAB", 4)
    rows = _table_fields(u8, start, count, DATA_TABLE_FIELDS)
    offset, sid = rows["byte_offset"][0], rows["stream_id"][0]
    j = np.searchsorted(ids, sid)
    known = (j < ids.size) & (ids[np.minimum(j, ids.size - 1)] == sid)
    if np.any((offset < first) | (offset > last)) or not known.all():
        return None
    m = ids.size
    packets = np.bincount(j, minlength=m)
    elements = np.zeros(m, np.int64)
    np.add.at(elements, j, rows["num_elements"][0])
    t0 = np.full(m, np.iinfo(np.int64).max, np.int64)
    t1 = np.full(m, np.iinfo(np.int64).min, np.int64)
    np.minimum.at(t0, j, rows["t_start"][0])
    np.maximum.at(t1, j, rows["t_end"][0])
    has_elements = np.ones(m, bool)
    has_times = np.ones(m, bool)
    np.logical_and.at(has_elements, j, rows["num_elements"][1])
    np.logical_and.at(has_times, j, rows["t_start"][1] & rows["t_end"][1])
    return packets, elements, t0, t1, has_elements, has_times


# packets -------------------------------------------------------------------------------------
class _Bins:
    """The most events in one time bin of each length (bins aligned to multiples of their length)."""

    def __init__(self, bins: list[int]):
        self.widths = bins
        self.current = [None] * len(bins)
        self.count = [0] * len(bins)
        self.peak = [0] * len(bins)

    def add(self, t: np.ndarray) -> None:
        """Take the next events' times (non-decreasing, after every earlier one)."""
        for k, w in enumerate(self.widths):
            b = t // w  # floor division: the bin index, negative times too
            cut = np.flatnonzero(b[1:] != b[:-1]) + 1
            runs = np.diff(np.concatenate(([0], cut, [b.size])))
            if b[0] == self.current[k]:
                runs[0] += self.count[k]  # the open bin goes on
            else:
                self.peak[k] = max(self.peak[k], self.count[k])
            if runs.size > 1:
                self.peak[k] = max(self.peak[k], int(runs[:-1].max()))
            self.count[k] = int(runs[-1])
            self.current[k] = int(b[-1])

    def peaks(self) -> dict[int, int]:
        return {w: max(self.peak[k], self.count[k]) for k, w in enumerate(self.widths)}


def _count_packets(f, start: int, end: int, chosen: dict[int, str], declared: set[int], decompress,
                   size_from: StreamDecl, bins: list[int]) -> StatsSummary:
    s = StatsSummary()
    peaks = _Bins(bins)
    last = np.iinfo(np.int64).min
    width, height = size_from.width, size_from.height
    f.seek(start)
    pos = start
    while pos < end:
        head = f.read(8)
        if len(head) < 8:
            raise _Declined
        sid, size = _PACKET_HEADER.unpack(head)
        if size < 0 or pos + 8 + size > end or sid not in declared:
            raise _Declined
        kind = chosen.get(sid)
        if kind is None:
            f.seek(size, os.SEEK_CUR)
        else:
            data = f.read(size)
            if len(data) < size:
                raise _Declined
            buf = decompress(data)
            if kind == "EVTS":
                at, n = _root_vector(buf, b"EVTS", _EVENT.itemsize)
                if n:
                    ev = np.frombuffer(buf, _EVENT, count=n, offset=at)
                    t = ev["t"]
                    if t[0] < last or np.any(t[1:] < t[:-1]) or np.any(ev["x"] >= width) or np.any(ev["y"] >= height):
                        raise _Declined  # the reader raises (or, with --repair, drops) such events
                    last = int(t[-1])
                    n_on = int(np.count_nonzero(ev["p"]))
                    s.events += n
                    s.on_events += n_on
                    s.off_events += n - n_on
                    if s.t_start_us is None:
                        s.t_start_us = int(t[0])
                    s.t_end_us = last
                    peaks.add(t)
            elif kind == "FRME":
                decode_frame(buf)
                s.frames += 1
            else:
                fields = IMU_FIELDS if kind == "IMUS" else TRIGGER_FIELDS
                at, n = _root_vector(buf, _IDENT[kind], 4)
                _table_fields(np.frombuffer(buf, np.uint8), at, n, fields)
                if kind == "IMUS":
                    s.imu += n
                else:
                    s.triggers += n
        pos += 8 + size
    s.peak_events_per_bin = peaks.peaks()
    return s
