"""N-MNIST / N-Caltech101 binary files (ATIS saccade recordings, Orchard et al. 2015).

Each event is 5 bytes (40 bits), most significant first::

    byte 0: x (8 bits)    byte 1: y (8 bits)
    byte 2: bit 7 polarity (1 = ON), bits 6-0 = t[22:16]
    byte 3: t[15:8]       byte 4: t[7:0]          (t: 23-bit microseconds)

A record with ``y == 240`` is not an event but a timestamp-overflow marker: every
later timestamp is shifted by 2^13 µs. That constant is the one the datasets'
own reader (``Read_Ndataset.m``) and tonic use; the recordings (≤ 0.3 s) never
reach the 23-bit range, so it does not matter in practice, but the reader keeps
the convention rather than inventing another.

The files carry no sensor size and no magic bytes (detected by the ``.bin``
extension). Sensor size: ``width``/``height`` when given; else 34×34 when every
coordinate fits (N-MNIST digits are 34×34 crops); else the largest x/y plus one
(N-Caltech101 samples are crops of the 304×240 ATIS of varying size). That scan
reads the whole file; its answer is remembered for the file (path, size, change
time) so that re-opening it — every seek of the player does — costs nothing.

Seek points: a token is the record of an event with the overflow markers before
it in the bits above (:func:`~evsort.inspection.io.seek_points.record_token`);
resuming there restores the time offset those markers added.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numba
import numpy as np

from ..events import Events, RecordingChunk
from .base import MAX_CHUNK_EVENTS, Reader, StreamInfo, register_reader
from .seek_points import RECORD_TOKEN_BITS, SEEK_POINT_EVENTS, record_token, row_points

RECORD_BYTES = 5
OVERFLOW_Y = 240
OVERFLOW_STEP_US = 1 << 13
NMNIST_SIZE = 34
#: largest raw timestamp of a record (23 bits)
RAW_T_LIMIT = 1 << 23
#: sensor sizes scanned, by (path, size, change time): re-opening a file (each seek) does not scan it again
_SCANNED: dict[tuple[str, int, int], tuple[int, int, str]] = {}
_SCANNED_FILES = 64


@numba.njit(cache=True, nogil=True)
def _decode(buf, t_offset, t, x, y, p):
    """Decode 5-byte records; returns (events, new time offset, overflow markers)."""
    n = buf.shape[0] // RECORD_BYTES
    k = 0
    ovf = 0
    off = t_offset
    for i in range(n):
        o = i * RECORD_BYTES
        yy = buf[o + 1]
        if yy == OVERFLOW_Y:
            off += OVERFLOW_STEP_US
            ovf += 1
            continue
        b2 = buf[o + 2]
        t[k] = off + ((np.int64(b2 & 0x7F) << 16) | (np.int64(buf[o + 3]) << 8) | np.int64(buf[o + 4]))
        x[k] = buf[o]
        y[k] = yy
        p[k] = 1 if (b2 & 0x80) else -1
        k += 1
    return k, off, ovf


@numba.njit(cache=True, nogil=True)
def _max_xy(buf):
    n = buf.shape[0] // RECORD_BYTES
    mx = -1
    my = -1
    for i in range(n):
        o = i * RECORD_BYTES
        if buf[o + 1] == OVERFLOW_Y:
            continue
        if buf[o] > mx:
            mx = buf[o]
        if buf[o + 1] > my:
            my = buf[o + 1]
    return mx, my


@numba.njit(cache=True, nogil=True)
def _encode(t, x, y, p, carry, out):
    """Write events (t non-decreasing, ≥ 0) as 5-byte records into ``out``, overflow markers where the 23-bit
    field runs out; ``carry[0]`` is the time the markers written so far added. Returns the bytes written
    (``out`` needs ``5 * (len(t) + (t[-1] - carry[0]) // 8192 + 1)``)."""
    off = carry[0]
    k = 0
    for i in range(t.shape[0]):
        while t[i] - off >= RAW_T_LIMIT:
            out[k] = 0
            out[k + 1] = OVERFLOW_Y
            out[k + 2] = 0
            out[k + 3] = 0
            out[k + 4] = 0
            off += OVERFLOW_STEP_US
            k += RECORD_BYTES
        raw = t[i] - off
        out[k] = x[i]
        out[k + 1] = y[i]
        out[k + 2] = ((raw >> 16) & 0x7F) | (0x80 if p[i] > 0 else 0)
        out[k + 3] = (raw >> 8) & 0xFF
        out[k + 4] = raw & 0xFF
        k += RECORD_BYTES
    carry[0] = off
    return k


class BinEncoder:
    """Writes events as 40-bit ``.bin`` records, part after part (the tests' and benches' long files).

    Only x < 256, y < 240 and t ≥ 0 fit the format; times must not go back between parts.
    """

    def __init__(self):
        self._carry = np.zeros(1, np.int64)

    def encode(self, events: Events) -> bytes:
        t = np.ascontiguousarray(events.t, np.int64)
        if len(t) == 0:
            return b""
        if int(t[0]) < self._carry[0] or int(events.x.max()) > 255 or int(events.y.max()) >= OVERFLOW_Y:
            raise ValueError("ATIS .bin holds t >= 0 (not going back), x < 256 and y < 240 only")
        out = np.empty(RECORD_BYTES * (len(t) + (int(t[-1]) - int(self._carry[0])) // OVERFLOW_STEP_US + 1), np.uint8)
        n = _encode(t, np.ascontiguousarray(events.x), np.ascontiguousarray(events.y),
                    np.ascontiguousarray(events.p), self._carry, out)
        return out[:n].tobytes()


def encode_bin(events: Events) -> bytes:
    """A whole ``.bin`` file of ``events`` (see :class:`BinEncoder`)."""
    return BinEncoder().encode(events)


@register_reader
class AtisBinReader(Reader):
    """N-MNIST / N-Caltech101 40-bit ``.bin`` event files.

    Parameters
    ----------
    path : path-like
        The file.
    repair : bool
        Drop events that break the event model (and a truncated last record) instead of raising.
    width, height : int, optional
        Sensor size (see module docs for the default).
    chunk_events : int
        Records decoded per chunk.
    """

    format = "atis-bin"
    extensions = (".bin",)
    description = "N-MNIST / N-Caltech101 40-bit binary (x8 y8 p1 t23)"
    has_magic = False

    def __init__(self, path, *, repair: bool = False, width: int | None = None, height: int | None = None,
                 chunk_events: int = MAX_CHUNK_EVENTS):
        super().__init__(path, repair=repair)
        self.chunk_events = max(1, int(chunk_events))
        size = self.path.stat().st_size
        if size == 0:
            raise self.error("file is empty", offset=0)
        self.n_records = size // RECORD_BYTES
        self.trailing = size % RECORD_BYTES
        #: events between the seek points handed on while reading
        self.seek_point_events = SEEK_POINT_EVENTS
        size_from = "given"
        if width is None or height is None:
            gw, gh, size_from = self._scanned_size()
            width = gw if width is None else width
            height = gh if height is None else height
        self.info = StreamInfo(str(self.path), self.format, int(width), int(height), ["events"],
                               {"sensor_size_from": size_from})

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        return False

    def _scanned_size(self) -> tuple[int, int, str]:
        """``(width, height, how)`` from the largest coordinates in the file (remembered per file)."""
        st = self.file_stat
        key = (str(self.path.resolve()), int(st.st_size), int(st.st_mtime_ns))
        known = _SCANNED.get(key)
        if known is not None:
            return known
        mx = my = -1
        for buf, _ in self._blocks():
            a, b = _max_xy(buf)
            mx, my = max(mx, int(a)), max(my, int(b))
        if mx < NMNIST_SIZE and my < NMNIST_SIZE:
            found = (NMNIST_SIZE, NMNIST_SIZE, "N-MNIST 34x34 (all coordinates fit)")
        else:
            found = (mx + 1, my + 1, "largest x/y + 1")
        if len(_SCANNED) >= _SCANNED_FILES:
            _SCANNED.pop(next(iter(_SCANNED)))
        _SCANNED[key] = found
        return found

    # seeking: a token is the record of an event, with the overflow markers before it in the bits above ----
    def resume_at(self, token: int) -> None:
        self._start_record, self._start_markers = record_token(self, token, self.n_records)

    def _raise_at(self, chunk: RecordingChunk, reason: str, index: int):
        rec = chunk.extra.get("records")
        if rec is None:
            super()._raise_at(chunk, reason, index)
        ev = chunk.events
        raise self.error(f"{reason} (t={int(ev.t[index])} us, x={int(ev.x[index])}, y={int(ev.y[index])}, "
                         f"sensor {ev.width}x{ev.height}); use --repair to drop such events",
                         offset=int(chunk.extra["byte_offset"]) + int(rec[index]) * RECORD_BYTES)

    def _blocks(self, first_record: int = 0) -> Iterator[tuple[np.ndarray, int]]:
        step = self.chunk_events * RECORD_BYTES
        with open(self.path, "rb") as f:
            off = first_record * RECORD_BYTES
            f.seek(off)
            end = self.n_records * RECORD_BYTES
            while off < end:
                b = f.read(min(step, end - off))
                if not b:
                    break
                yield np.frombuffer(b, np.uint8), off
                off += len(b)

    def _chunks(self) -> Iterator[RecordingChunk]:
        w, h = self.width, self.height
        start = getattr(self, "_start_record", 0)
        overflow = getattr(self, "_start_markers", 0) if start else 0
        t_off = np.int64(overflow * OVERFLOW_STEP_US)
        t_before = None
        for buf, off in self._blocks(start):
            n = buf.shape[0] // RECORD_BYTES
            t = np.empty(n, np.int64)
            x = np.empty(n, np.uint16)
            y = np.empty(n, np.uint16)
            p = np.empty(n, np.int8)
            k, t_off, ovf = _decode(buf, t_off, t, x, y, p)
            extra = {"byte_offset": off, "bytes_per_event": RECORD_BYTES}
            pts_t, pts_k = row_points(t[:k], t_before, self.seek_point_events)
            records = pts_k
            if k != n:
                # overflow markers shift records: errors need each event's own record
                extra["records"] = np.flatnonzero(buf[1::RECORD_BYTES][:n] != OVERFLOW_Y)
                records = extra["records"][pts_k]
            # the markers before an event's record: those of earlier chunks and the chunk's records that are no event
            markers = overflow + records - pts_k
            extra["resume_points"] = (pts_t, (records + off // RECORD_BYTES) | (markers << RECORD_TOKEN_BITS))
            overflow += int(ovf)
            if k:
                t_before = int(t[k - 1])
            yield RecordingChunk(Events(t[:k], x[:k], y[:k], p[:k], w, h), extra=extra)
        self.info.metadata["overflow_markers"] = overflow
        if self.trailing:
            if not self.repair:
                raise self.error(f"file ends inside a 5-byte record ({self.trailing} bytes left); truncated file",
                                 offset=self.n_records * RECORD_BYTES)
            self.repaired["truncated record"] = self.repaired.get("truncated record", 0) + 1
