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
(N-Caltech101 samples are crops of the 304×240 ATIS of varying size).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numba
import numpy as np

from ..events import Events, RecordingChunk
from .base import MAX_CHUNK_EVENTS, Reader, StreamInfo, register_reader

RECORD_BYTES = 5
OVERFLOW_Y = 240
OVERFLOW_STEP_US = 1 << 13
NMNIST_SIZE = 34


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
        size_from = "given"
        if width is None or height is None:
            mx = my = -1
            for buf, _ in self._blocks():
                a, b = _max_xy(buf)
                mx, my = max(mx, int(a)), max(my, int(b))
            if mx < NMNIST_SIZE and my < NMNIST_SIZE:
                gw, gh, size_from = NMNIST_SIZE, NMNIST_SIZE, "N-MNIST 34x34 (all coordinates fit)"
            else:
                gw, gh, size_from = mx + 1, my + 1, "largest x/y + 1"
            width = gw if width is None else width
            height = gh if height is None else height
        self.info = StreamInfo(str(self.path), self.format, int(width), int(height), ["events"],
                               {"sensor_size_from": size_from})

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        return False

    def _raise_at(self, chunk: RecordingChunk, reason: str, index: int):
        rec = chunk.extra.get("records")
        if rec is None:
            super()._raise_at(chunk, reason, index)
        ev = chunk.events
        raise self.error(f"{reason} (t={int(ev.t[index])} us, x={int(ev.x[index])}, y={int(ev.y[index])}, "
                         f"sensor {ev.width}x{ev.height}); use --repair to drop such events",
                         offset=int(chunk.extra["byte_offset"]) + int(rec[index]) * RECORD_BYTES)

    def _blocks(self) -> Iterator[tuple[np.ndarray, int]]:
        step = self.chunk_events * RECORD_BYTES
        with open(self.path, "rb") as f:
            off = 0
            end = self.n_records * RECORD_BYTES
            while off < end:
                b = f.read(min(step, end - off))
                if not b:
                    break
                yield np.frombuffer(b, np.uint8), off
                off += len(b)

    def _chunks(self) -> Iterator[RecordingChunk]:
        w, h = self.width, self.height
        t_off = np.int64(0)
        overflow = 0
        for buf, off in self._blocks():
            n = buf.shape[0] // RECORD_BYTES
            t = np.empty(n, np.int64)
            x = np.empty(n, np.uint16)
            y = np.empty(n, np.uint16)
            p = np.empty(n, np.int8)
            k, t_off, ovf = _decode(buf, t_off, t, x, y, p)
            overflow += int(ovf)
            extra = {"byte_offset": off, "bytes_per_event": RECORD_BYTES}
            if k != n:
                # overflow markers shift records: errors need each event's own record
                extra["records"] = np.flatnonzero(buf[1::RECORD_BYTES][:n] != OVERFLOW_Y)
            yield RecordingChunk(Events(t[:k], x[:k], y[:k], p[:k], w, h), extra=extra)
        self.info.metadata["overflow_markers"] = overflow
        if self.trailing:
            if not self.repair:
                raise self.error(f"file ends inside a 5-byte record ({self.trailing} bytes left); truncated file",
                                 offset=self.n_records * RECORD_BYTES)
            self.repaired["truncated record"] = self.repaired.get("truncated record", 0) + 1
