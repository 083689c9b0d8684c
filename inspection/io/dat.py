"""Prophesee / Chronocam DAT reader (``Event2d`` and ``EventCD``, versions 1 and 2).

Layout: ``%`` header lines (``% Data file containing N9Chronocam7Event2dE events.``,
``% Version 2``, ``% Date ...``, sometimes ``% Width``/``% Height``), then one byte
event type and one byte event size, then fixed 8-byte little-endian records::

    bytes 0-3   timestamp, µs (unsigned 32-bit; wraps every 71.6 min)
    bytes 4-7   version 2: x bits 0-13, y bits 14-27, polarity bits 28-31
                version 1: x bits 0-8,  y bits 9-16,  polarity bits 17-20

Type 0x00 is ``Event2d``, 0x0C ``EventCD``; both carry CD events in this
layout. A timestamp that steps back by more than 2**31 µs is a wrap of the
32-bit counter. Polarity must be 0 or 1; anything else is reported as a bad
event at its exact byte offset.

Many DAT files (N-CARS crops among them) name no sensor size. The reader then
scans the file once for the largest x and y (a numba pass over the records,
bounded memory) and uses those + 1; ``info.metadata["sensor_size_source"]``
says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Iterator

import numba
import numpy as np

from ..events import Events, RecordingChunk
from ._prophesee_header import read_header, sniffed_header
from .base import MAX_CHUNK_EVENTS, Reader, StreamInfo, register_reader
from .seek_points import RECORD_TOKEN_BITS, record_token

RECORD_BYTES = 8
#: Records between the seek points handed on while reading.
SEEK_POINT_RECORDS = 1 << 15
_TYPES = {0x00: "Event2d", 0x0C: "EventCD"}


@numba.njit(cache=True, nogil=True)
def decode_dat(rec, version, state, t_out, x_out, y_out, p_out):
    """Decode ``rec`` (n×2 uint32: timestamp, packed address) into the columns.

    ``state`` holds ``[wrap offset µs, last timestamp]`` across blocks.
    """
    offset = state[0]
    last = state[1]
    half = np.int64(1) << 31
    for i in range(rec.shape[0]):
        t = np.int64(rec[i, 0]) + offset
        if t < last - half:
            offset += np.int64(1) << 32
            t += np.int64(1) << 32
        last = t
        a = np.int64(rec[i, 1])
        if version >= 2:
            x = a & 0x3FFF
            y = (a >> 14) & 0x3FFF
            pol = (a >> 28) & 0xF
        else:
            x = a & 0x1FF
            y = (a >> 9) & 0xFF
            pol = (a >> 17) & 0xF
        t_out[i] = t
        x_out[i] = x
        y_out[i] = y
        # 0 marks a polarity that is neither 0 nor 1, so validation names the record.
        p_out[i] = 1 if pol == 1 else (-1 if pol == 0 else 0)
    state[0] = offset
    state[1] = last


@numba.njit(cache=True, nogil=True)
def dat_max_xy(rec, version, mx, my):
    """Largest x and y of the records, starting from ``mx``, ``my``."""
    for i in range(rec.shape[0]):
        a = np.int64(rec[i, 1])
        if version >= 2:
            x = a & 0x3FFF
            y = (a >> 14) & 0x3FFF
        else:
            x = a & 0x1FF
            y = (a >> 9) & 0xFF
        if x > mx:
            mx = x
        if y > my:
            my = y
    return mx, my


@register_reader
class DatReader(Reader):
    """Prophesee/Chronocam ``.dat`` CD event files (N-CARS, ATIS, Gen1 automotive).

    Parameters
    ----------
    path : str or os.PathLike
        The ``.dat`` file.
    repair : bool
        Drop events that break the event model instead of raising.
    chunk_events : int
        Records read and decoded at a time (the largest chunk; memory stays at that).
    """

    format = "dat"
    extensions: ClassVar[tuple[str, ...]] = (".dat",)
    description = "Prophesee DAT (Event2d/EventCD, 8-byte records; v1/v2)"
    has_magic = True

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        hdr = sniffed_header(head)
        if hdr is None or not hdr.lines:
            return False
        # Some DAT headers hold only a date; the extension then decides.
        return hdr.is_dat() or (path.suffix.lower() == ".dat" and hdr.evt_version() is None)

    def __init__(self, path, *, repair: bool = False, chunk_events: int = MAX_CHUNK_EVENTS):
        super().__init__(path, repair=repair)
        self.chunk_events = max(1, int(chunk_events))
        hdr = read_header(self.path, kind="DAT", head=self.sniffed_head, size=self.file_stat.st_size)
        self.header = hdr
        if hdr.evt_version() is not None:
            raise self.error(f"header says RAW EVT {hdr.evt_version()}, not DAT: open it as a RAW file", offset=0)
        version_s = hdr.get("Version")
        try:
            self.version = int(version_s) if version_s is not None else 2
        except ValueError:
            raise self.error(f"unknown DAT version {version_s!r} (supported: 1, 2)", offset=0) from None
        if self.version not in (1, 2):
            raise self.error(f"unknown DAT version {self.version} (supported: 1, 2)", offset=0)
        size = self.file_stat.st_size
        if hdr.whole_file is not None:
            ts = hdr.whole_file[hdr.length : hdr.length + 2]
        else:
            with open(self.path, "rb") as f:
                f.seek(hdr.length)
                ts = f.read(2)
        if len(ts) < 2:
            raise self.error("truncated DAT file: no event type/size bytes after the header", offset=hdr.length)
        ev_type, ev_size = ts[0], ts[1]
        if ev_type not in _TYPES:
            raise self.error(
                f"DAT event type 0x{ev_type:02X} is not a CD event type (supported: 0x00 Event2d, 0x0C EventCD)",
                offset=hdr.length,
            )
        if ev_size != RECORD_BYTES:
            raise self.error(f"DAT event size {ev_size} bytes, expected {RECORD_BYTES}", offset=hdr.length + 1)
        self.data_offset = hdr.length + 2
        body = size - self.data_offset
        self.n_records = body // RECORD_BYTES
        tail = body % RECORD_BYTES
        if tail and not repair:
            raise self.error(
                f"file ends inside an 8-byte event record ({tail} trailing byte(s)): truncated file; "
                "use --repair to ignore them",
                offset=size - tail,
            )
        if tail:
            self.repaired["truncated final record"] = 1
        meta = hdr.metadata()
        meta.update(dat_version=self.version, event_type=_TYPES[ev_type], header_bytes=hdr.length)
        geom = hdr.sensor_size()
        if geom is not None:
            width, height, _ = geom
            meta["sensor_size_source"] = "header"
        else:
            width, height = self._scan_sensor_size()
            meta["sensor_size_source"] = "scan (header names no size: largest x/y seen + 1)"
        self.info = StreamInfo(
            path=str(self.path),
            format=self.format,
            width=width,
            height=height,
            streams=["events"],
            metadata=meta,
            event_count=None if repair else self.n_records,
        )

    def _records(self) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(record index, n×2 uint32 view)`` blocks of at most :attr:`chunk_events` records."""
        first = getattr(self, "_start_record", 0)
        small = self.header.whole_file
        if small is not None and len(small) >= self.data_offset + self.n_records * RECORD_BYTES:
            # the header read took the whole (small) file
            rec = np.frombuffer(small, "<u4", count=2 * self.n_records, offset=self.data_offset)
            yield first, rec.reshape(self.n_records, 2)[first:]
            return
        step = self.chunk_events
        buf = np.empty(min(step, max(self.n_records, 1)) * RECORD_BYTES, dtype=np.uint8)
        with open(self.path, "rb") as f:
            f.seek(self.data_offset + first * RECORD_BYTES)
            i = first
            while i < self.n_records:
                n = min(step, self.n_records - i)
                got = f.readinto(memoryview(buf)[: n * RECORD_BYTES])
                if got < n * RECORD_BYTES:
                    raise self.error("file shrank while reading", offset=self.data_offset + i * RECORD_BYTES + got)
                yield i, buf[: n * RECORD_BYTES].view("<u4").reshape(n, 2)
                i += n

    def _scan_sensor_size(self) -> tuple[int, int]:
        mx = my = -1
        for _, rec in self._records():
            mx, my = dat_max_xy(rec, self.version, mx, my)
        return int(mx) + 1, int(my) + 1

    # seeking: a token is a record index, with the 32-bit wraps before it in the bits above ------------
    def resume_at(self, token: int) -> None:
        self._start_record, self._start_wraps = record_token(self, token, self.n_records)

    def _chunks(self) -> Iterator[RecordingChunk]:
        state = np.array([0, np.iinfo(np.int64).min // 2], dtype=np.int64)
        if getattr(self, "_start_record", 0):
            # the wraps before the seek point; its own time is no step back from their offset
            state[0] = state[1] = np.int64(self._start_wraps) << 32
        w, h = self.info.width, self.info.height
        for i, rec in self._records():
            n = rec.shape[0]
            t = np.empty(n, np.int64)
            x = np.empty(n, np.uint16)
            y = np.empty(n, np.uint16)
            p = np.empty(n, np.int8)
            decode_dat(rec, self.version, state, t, x, y, p)
            k = np.arange(0, n, SEEK_POINT_RECORDS, dtype=np.int64)
            wraps = (t[k] - rec[k, 0].astype(np.int64)) >> 32
            points = (t[k], (k + i) | (wraps << RECORD_TOKEN_BITS))
            yield RecordingChunk(
                events=Events(t, x, y, p, w, h),
                extra={"byte_offset": self.data_offset + i * RECORD_BYTES, "bytes_per_event": RECORD_BYTES,
                       "resume_points": points},
            )
