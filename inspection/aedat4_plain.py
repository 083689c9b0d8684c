"""The parts of AEDAT 4.0 reading that need no compiled kernel: flatbuffer tables, the IOHeader,
the infoNode, frame packets, compression names and the Zstandard / python-lz4 decompression.

They live here, outside :mod:`evsort.inspection.io`, because importing anything in that package
registers every format, and the readers import numba (~0.6 s). The compiled reader
(:mod:`evsort.inspection.io.aedat4`) imports them from here; :mod:`.aedat4_summary` uses them
to describe a file (``evsort info``) in a process that never imports numba.
"""

from __future__ import annotations

import functools
import struct
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_SCALARS: dict[str, struct.Struct] = {}  # scalar field formats, compiled once

#: IOHeader enum value -> name (the name DV writes in the infoNode ``compression`` attribute).
COMPRESSION_NAMES = {0: "NONE", 1: "LZ4", 2: "LZ4_HIGH", 3: "ZSTD", 4: "ZSTD_HIGH"}

#: typeIdentifier -> evsort stream name and dv's default output name
KNOWN_TYPES = {"EVTS": "events", "FRME": "frames", "IMUS": "imu", "TRIG": "triggers"}

#: Keys read from a stream node's attrs (first three) and from its info node (the rest).
INFO_KEYS = ("compression", "originalOutputName", "typeIdentifier", "sizeX", "sizeY", "source", "tsOffset")
INFO_STREAM_KEYS = 3

#: IMU sample fields (packed rows: t @0, temperature @8, accelerometer @12, gyroscope @24, magnetometer @36)
IMU_FIELDS = {
    "t": (0, "<i8"), "temperature": (1, "<f4"), "ax": (2, "<f4"), "ay": (3, "<f4"), "az": (4, "<f4"),
    "gx": (5, "<f4"), "gy": (6, "<f4"), "gz": (7, "<f4"), "mx": (8, "<f4"), "my": (9, "<f4"), "mz": (10, "<f4"),
}
#: Trigger fields: time and dv's TriggerType code.
TRIGGER_FIELDS = {"t": (0, "<i8"), "kind": (1, "i1")}
#: FileDataTable entry fields: column -> (field index, numpy dtype); PacketInfo's first member is the stream id.
DATA_TABLE_FIELDS = {
    "byte_offset": (0, "<i8"),
    "stream_id": (1, "<i4"),
    "num_elements": (2, "<i8"),
    "t_start": (3, "<i8"),
    "t_end": (4, "<i8"),
}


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


class CodecError(ValueError):
    """Compressed data that does not decompress (corrupt or truncated frame)."""


# flatbuffer tables -------------------------------------------------------------------
@functools.lru_cache(maxsize=64)
def _vtable_struct(fields: int) -> struct.Struct:
    return struct.Struct(f"<{fields}H")


def need(buf, pos: int, size: int, what: str) -> None:
    """Raise :class:`FlatbufferError` unless ``size`` bytes at ``pos`` lie inside ``buf``."""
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
        need(buf, pos, 4, "table")
        vt = pos - _I32.unpack_from(buf, pos)[0]
        need(buf, vt, 4, "vtable")
        vlen, tlen = struct.unpack_from("<HH", buf, vt)
        if vlen < 4 or vlen % 2:
            raise FlatbufferError(f"vtable length {vlen} is invalid", vt)
        need(buf, vt, vlen, "vtable")
        need(buf, pos, tlen, "table body")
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
        need(self.buf, p, size, f"field {index}")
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
        need(self.buf, target, 4, what)
        return target

    def vector(self, index: int, elem_size: int) -> tuple[int, int]:
        """``(start of the elements, count)`` of vector field ``index``; ``(0, 0)`` when absent."""
        v = self._target(index, "vector")
        if v is None:
            return 0, 0
        n = _U32.unpack_from(self.buf, v)[0]
        need(self.buf, v + 4, n * elem_size, f"vector of {n} x {elem_size} bytes")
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
        need(buf, 0, 4, "size prefix")
        size = _U32.unpack_from(buf, 0)[0]
        if size + 4 > len(buf):
            raise FlatbufferError(f"size prefix says {size} bytes but only {len(buf) - 4} follow", 0)
        base = 4
    need(buf, base, 8 if identifier else 4, "root offset")
    if identifier is not None and bytes(buf[base + 4 : base + 8]) != identifier:
        found = bytes(buf[base + 4 : base + 8])
        raise FlatbufferError(f"file identifier is {found!r}, expected {identifier!r}", base + 4)
    return Table(buf, base + _U32.unpack_from(buf, base)[0])


# packets -------------------------------------------------------------------------------
def decode_header(buf) -> tuple[int, int, bytes]:
    """``(compression, dataTablePosition, infoNode bytes)`` of an IOHeader buffer (no prefix)."""
    t = root(buf, b"IOHE")
    info = t.string(2)
    if info is None:
        raise FlatbufferError("IOHeader has no infoNode (the stream description)", t.pos)
    return t.scalar(0, "i"), t.scalar(1, "q", -1), info


#: OpenCV depth code -> numpy dtype (AEDAT4 frames use 8U and 16U only)
_DEPTHS = {0: np.dtype(np.uint8), 2: np.dtype("<u2")}


@dataclass
class DecodedFrame:
    """One FRME packet."""

    timestamp: int
    start_of_frame: int
    end_of_frame: int
    start_of_exposure: int
    end_of_exposure: int
    has_exposure: bool
    format: int
    position_x: int
    position_y: int
    image: np.ndarray  # (sizeY, sizeX) or (sizeY, sizeX, channels)
    #: (positionX, positionY, sizeX, sizeY) when the frame is a region of interest
    roi: tuple[int, int, int, int] | None = None

    @property
    def t(self) -> int:
        """The frame's time as dv-processing reports it: exposure start when recorded."""
        return self.start_of_exposure if self.has_exposure else self.timestamp

    @property
    def exposure_us(self) -> int:
        return self.end_of_exposure - self.start_of_exposure if self.has_exposure else 0


def frame_layout(code: int) -> tuple[np.dtype, int]:
    """``(pixel dtype, channels)`` of an OpenCV type code; ValueError when not an 8/16-bit one."""
    depth, channels = code & 7, (code >> 3) + 1
    if depth not in _DEPTHS or code < 0:
        raise ValueError(f"frame format {code} is not an 8- or 16-bit OpenCV image type")
    return _DEPTHS[depth], channels


def decode_frame(buf) -> DecodedFrame:
    """Decode a FRME packet; the image is copied out of the packet buffer."""
    t = root(buf, b"FRME", size_prefixed=True)
    code = t.scalar(5, "b")
    try:
        dtype, channels = frame_layout(code)
    except ValueError as e:
        raise FlatbufferError(str(e), t.pos) from None
    sx, sy = t.scalar(6, "h"), t.scalar(7, "h")
    if sx < 0 or sy < 0:
        raise FlatbufferError(f"frame size {sx}x{sy} is negative", t.pos)
    start, n = t.vector(10, 1)
    need_bytes = sx * sy * channels * dtype.itemsize
    if n != need_bytes:
        raise FlatbufferError(
            f"frame of {sx}x{sy}x{channels} ({dtype}) needs {need_bytes} pixel bytes, packet has {n}", start
        )
    px = np.frombuffer(buf, dtype=dtype, count=sx * sy * channels, offset=start) if need_bytes else np.zeros(0, dtype)
    shape = (sy, sx) if channels == 1 else (sy, sx, channels)
    return DecodedFrame(
        timestamp=t.scalar(0, "q"),
        start_of_frame=t.scalar(1, "q"),
        end_of_frame=t.scalar(2, "q"),
        start_of_exposure=t.scalar(3, "q"),
        end_of_exposure=t.scalar(4, "q"),
        has_exposure=t.has(3) or t.has(4),
        format=code,
        position_x=t.scalar(8, "h"),
        position_y=t.scalar(9, "h"),
        image=px.reshape(shape).astype(dtype.newbyteorder("="), copy=True),
    )


# compression ------------------------------------------------------------------------------
#: one zstd context per thread, shared by the files it reads (zstandard's contexts are not thread-safe)
_zstd_local = threading.local()


def decompress_zstd(data) -> bytes:
    """One whole Zstandard frame; :class:`CodecError` when it does not decompress or is truncated."""
    import zstandard

    dctx = getattr(_zstd_local, "dctx", None)
    if dctx is None:
        dctx = _zstd_local.dctx = zstandard.ZstdDecompressor()
    try:
        obj = dctx.decompressobj()
        out = obj.decompress(data)
    except zstandard.ZstdError as e:
        raise CodecError(f"Zstandard frame does not decompress: {e}") from None
    if not obj.eof:
        raise CodecError("Zstandard frame is truncated")
    return out


def decompress_lz4_python(data) -> bytes:
    """One whole LZ4 frame through python-lz4, also rejecting data trailing the frame."""
    import lz4.frame

    try:
        out, read = lz4.frame.decompress(data, return_bytes_read=True)
    except (RuntimeError, ValueError) as e:  # lz4 reports frame errors as RuntimeError
        raise CodecError(f"LZ4 frame does not decompress: {e}") from None
    if read != len(data):
        raise CodecError(f"{len(data) - read} bytes follow the LZ4 frame")
    return out


# the infoNode ----------------------------------------------------------------------------
@dataclass(slots=True)
class StreamDecl:
    """One stream as the infoNode declares it."""

    id: int
    type: str
    name: str
    width: int | None = None
    height: int | None = None
    source: str | None = None
    ts_offset: int | None = None
    compression: str | None = None

    def as_dict(self) -> dict:
        d = {"id": self.id, "type": self.type, "name": self.name}
        for key, v in (("width", self.width), ("height", self.height), ("source", self.source),
                       ("ts_offset", self.ts_offset), ("compression", self.compression)):
            if v is not None:
                d[key] = v
        return d


def _attrs(node) -> dict[str, str]:
    return {a.get("key"): (a.text or "") for a in node.findall("attr") if a.get("key") is not None}


def _int(text: str | None, sid, key: str) -> int | None:
    """``text`` as an integer (None when absent or empty); ``key`` of stream ``sid`` names it in the error."""
    if not text:
        return None
    try:
        return int(text)
    except ValueError:
        what = "stream id" if sid is None else f"stream {sid} {key}"
        raise ValueError(f"{what} is {text!r}, not an integer") from None


def info_rows_by_etree(xml: bytes) -> list[list[str | None]]:
    """Per stream node of an infoNode, its name and the values of :data:`INFO_KEYS`, by ``xml.etree``."""
    try:
        dv = ET.fromstring(xml)
    except ET.ParseError as e:
        raise ValueError(f"stream description is not valid XML ({e})") from None
    if dv.tag != "dv":
        raise ValueError(f"stream description's root element is <{dv.tag}>, expected <dv>")
    out = next((n for n in dv.findall("node") if n.get("name") == "outInfo"), None)
    if out is None:
        raise ValueError("stream description has no outInfo node")
    found = []
    for node in out.findall("node"):
        info_node = next((n for n in node.findall("node") if n.get("name") == "info"), None)
        a, info = _attrs(node), _attrs(info_node) if info_node is not None else {}
        found.append([node.get("name")] + [a.get(k) for k in INFO_KEYS[:INFO_STREAM_KEYS]]
                     + [info.get(k) for k in INFO_KEYS[INFO_STREAM_KEYS:]])
    return found


def streams_from_rows(found: list[list[str | None]]) -> list[StreamDecl]:
    """The declarations of per-stream rows (of the scanner or of ``xml.etree``); ValueError when they are wrong."""
    streams: list[StreamDecl] = []
    ids: set[int] = set()
    for name, compression, out_name, kind, size_x, size_y, source, ts_offset in found:
        sid = _int(name, None, "id")
        if sid is None:
            raise ValueError("a stream node has no id")
        if sid in ids:
            raise ValueError(f"stream id {sid} is declared twice")
        ids.add(sid)
        kind = kind or ""
        streams.append(
            StreamDecl(
                sid,
                kind,
                out_name or KNOWN_TYPES.get(kind, kind.lower() or f"stream{sid}"),
                _int(size_x, sid, "sizeX"),
                _int(size_y, sid, "sizeY"),
                source or None,
                _int(ts_offset, sid, "tsOffset"),
                compression or None,
            )
        )
    if not streams:
        raise ValueError("stream description declares no streams")
    return streams


def chosen_streams(streams: list[StreamDecl]) -> dict[str, StreamDecl]:
    """The stream read of each known type: the one with the lowest id (a second camera's are skipped)."""
    chosen: dict[str, StreamDecl] = {}
    for s in sorted(streams, key=lambda s: s.id):
        if s.type in KNOWN_TYPES and s.type not in chosen:
            chosen[s.type] = s
    return chosen


def stream_metadata(
    streams: list[StreamDecl], chosen: dict[str, StreamDecl], compression: int, table_note: str, totals: dict | None
) -> tuple[dict, int | None, int | None]:
    """``(metadata, event count, duration µs)`` a reader reports up front (counts from the data table)."""
    first = chosen.get("EVTS") or chosen.get("FRME")
    described = [s.as_dict() for s in streams]
    meta: dict = {
        "camera": first.source,
        "compression": COMPRESSION_NAMES[compression],
        "streams": described,
        "data_table": table_note,
    }
    if first.ts_offset is not None:
        meta["ts_offset_us"] = first.ts_offset
    skipped = [dict(d) for s, d in zip(streams, described) if chosen.get(s.type) is not s]
    if skipped:
        meta["skipped_streams"] = skipped
    count = duration = None
    if totals is not None:
        counts = {}
        for kind, s in chosen.items():
            tot = totals.get(s.id, {"elements": 0})
            if "elements" in tot:
                counts[KNOWN_TYPES[kind]] = tot["elements"]
        if counts:
            meta["counts"] = counts
        ev = chosen.get("EVTS")
        if ev is not None:
            tot = totals.get(ev.id, {"elements": 0})
            count = tot.get("elements")
            if "t_start" in tot:
                duration = tot["t_end"] - tot["t_start"]
            elif count == 0:
                duration = 0
    return meta, count, duration


def totals_by_stream(ids, packets, elements, t0, t1, has_elements, has_times) -> dict[int, dict]:
    """Per stream id with packets in the data table: ``packets``, and ``elements`` / ``t_start``, ``t_end``
    when every entry of the stream had them (the per-id arrays of a data table's sums)."""
    totals: dict[int, dict] = {}
    for j, sid in enumerate(ids.tolist()):
        if not packets[j]:
            continue
        entry: dict = {"packets": int(packets[j])}
        if has_elements[j]:
            entry["elements"] = int(elements[j])
        if has_times[j]:
            entry["t_start"] = int(t0[j])
            entry["t_end"] = int(t1[j])
        totals[sid] = entry
    return totals
