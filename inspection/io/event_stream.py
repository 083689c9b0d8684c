"""Event Stream ``.es`` files, version 2.x (neuromorphic-paris: sepia, loris, faery, cpphots).

Header: the ASCII bytes ``Event Stream``, three version bytes (major, minor,
patch), a type byte (0 generic, 1 DVS, 2 ATIS, 3 display, 4 colour) and, for DVS
and ATIS, ``uint16`` width and height (little-endian).

The body is a byte-coded state machine with time deltas:

* **DVS** (type 1). In the idle state ``0xFF`` is an *overflow* (add 127 µs),
  ``0xFE`` a *reset* (ignored); any other byte starts an event: bits 7-1 are the
  time elapsed since the previous event (0-126 µs), bit 0 ``is_increase``. Four
  bytes follow: ``x`` (uint16 LE), ``y`` (uint16 LE).
* **ATIS** (type 2). Idle bytes ``0b111111xx`` are a reset (``xx == 0``) or an
  overflow adding ``63 * xx`` µs; otherwise bits 7-2 are the time delta, bit 1
  the polarity and bit 0 ``is_tc``; four bytes of x, y follow. ``is_tc == 1``
  marks a threshold crossing (half an exposure measurement): such events are
  skipped and counted in ``info.metadata["exposure_events_skipped"]``; only
  change detections (DVS events) are returned.

Rows: Event Stream counts ``y`` from the *bottom* of the sensor (the Paris
group's convention); evsort counts rows from the top, so the reader returns
``height - 1 - y`` — the same image faery produces. A file that ends inside an event
raises :class:`FormatError` at the event's first byte.

Seek points: times are deltas, so restarting needs the byte where an event
begins *and* the absolute time before it. Both must fit one 64-bit token, so a
point is taken only at an event that begins in the first :data:`SEEK_SLACK_BYTES`
bytes of a :data:`SEEK_WINDOW_BYTES` window of the file (and is the first event of
its time): the token holds the window number, the event's place in the window and
the time base (:func:`seek_token`). That keeps points for files up to
``2**SEEK_WINDOW_NUMBER_BITS`` windows (64 GiB) and time bases below
``2**SEEK_TIME_BITS`` µs (9.5 hours); beyond, the file has no further points (a seek
there decodes from the last one).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numba
import numpy as np

from ..events import Events, RecordingChunk
from .base import MAX_CHUNK_EVENTS, Reader, StreamInfo, register_reader

MAGIC = b"Event Stream"
TYPE_GENERIC, TYPE_DVS, TYPE_ATIS, TYPE_DISPLAY, TYPE_COLOR = range(5)
_TYPE_NAMES = {0: "generic", 1: "DVS", 2: "ATIS", 3: "asynchronous display", 4: "colour"}
HEADER_BYTES = 20

# kernel state slots: the byte machine, then the pending seek point (see _decode)
_S_STATE, _S_T, _S_X, _S_Y, _S_POL, _S_TC, _S_START, _S_CAND, _S_CAND_T, _S_WINDOW, _S_LAST = range(11)
_STATE_SLOTS = 11

#: bits of the byte offset inside a seek window (a window is 4 KiB: ~800 events)
SEEK_WINDOW_BITS = 12
SEEK_WINDOW_BYTES = 1 << SEEK_WINDOW_BITS
#: a point's event begins this close to its window's start (5-byte events: some event nearly always does)
SEEK_SLACK_BITS = 4
SEEK_SLACK_BYTES = 1 << SEEK_SLACK_BITS
#: bits of the window number and of the time base in a token (4 + 24 + 35 = 63)
SEEK_WINDOW_NUMBER_BITS = 24
SEEK_TIME_BITS = 35
_TIME_SHIFT = SEEK_SLACK_BITS + SEEK_WINDOW_NUMBER_BITS


@numba.njit(cache=True, nogil=True)
def seek_token(offset, t_base):
    """The token of a point at byte ``offset`` (an event's first byte, near a window start) with time ``t_base``."""
    return (t_base << _TIME_SHIFT) | ((offset >> SEEK_WINDOW_BITS) << SEEK_SLACK_BITS) | (
        offset & (SEEK_SLACK_BYTES - 1))


def token_place(token: int) -> tuple[int, int]:
    """``(byte offset, time base)`` of a token (the inverse of :func:`seek_token`)."""
    token = int(token)
    window = (token >> SEEK_SLACK_BITS) & ((1 << SEEK_WINDOW_NUMBER_BITS) - 1)
    return (window << SEEK_WINDOW_BITS) | (token & (SEEK_SLACK_BYTES - 1)), token >> _TIME_SHIFT


@numba.njit(cache=True, nogil=True)
def _decode(buf, base, atis, height, state, columns, offs, counts, points):
    """Run the DVS/ATIS byte state machine over ``buf`` (file offset ``base``) into ``columns = (t, x, y, p)``.

    ``state`` carries the machine between blocks; ``offs`` receives each event's file offset. Returns the number
    of events.
    ``counts[0]`` accumulates skipped exposure (threshold-crossing) events; ``counts[1]`` is set to the number of
    seek points written to ``points`` (n×2: time, token; room for one per window of ``buf`` and one more).
    An event that begins near a window start is a candidate; it becomes a point when it is a change detection
    later than every event returned before it (so no event of its time lies before it).
    """
    t, x, y, p = columns
    k = 0
    n_points = 0
    st = state[_S_STATE]
    tt = state[_S_T]
    for i in range(buf.shape[0]):
        b = np.int64(buf[i])
        if st == 0:
            t_base = tt
            if atis:
                if (b >> 2) == 0x3F:
                    tt += 63 * (b & 0x3)
                    continue
                tt += b >> 2
                state[_S_POL] = (b >> 1) & 1
                state[_S_TC] = b & 1
            else:
                if b == 0xFF:
                    tt += 127
                    continue
                if b == 0xFE:
                    continue
                tt += b >> 1
                state[_S_POL] = b & 1
                state[_S_TC] = 0
            o = base + i
            state[_S_START] = o
            window = o >> SEEK_WINDOW_BITS
            state[_S_CAND] = -1
            if ((o & (SEEK_WINDOW_BYTES - 1)) < SEEK_SLACK_BYTES and window != state[_S_WINDOW]
                    and window < (1 << SEEK_WINDOW_NUMBER_BITS) and t_base < (np.int64(1) << SEEK_TIME_BITS)):
                state[_S_CAND] = o
                state[_S_CAND_T] = t_base
            st = 1
        elif st == 1:
            state[_S_X] = b
            st = 2
        elif st == 2:
            state[_S_X] |= b << 8
            st = 3
        elif st == 3:
            state[_S_Y] = b
            st = 4
        else:
            yy = state[_S_Y] | (b << 8)
            st = 0
            if state[_S_TC]:
                counts[0] += 1
                continue
            if state[_S_CAND] >= 0 and tt > state[_S_LAST]:
                points[n_points, 0] = tt
                points[n_points, 1] = seek_token(state[_S_CAND], state[_S_CAND_T])
                n_points += 1
                state[_S_WINDOW] = state[_S_CAND] >> SEEK_WINDOW_BITS
            state[_S_LAST] = tt
            t[k] = tt
            x[k] = state[_S_X]
            # stored rows count from the bottom; out-of-range rows become 0xFFFF for validation
            y[k] = height - 1 - yy if yy < height else 0xFFFF
            p[k] = 1 if state[_S_POL] else -1
            offs[k] = state[_S_START]
            k += 1
    state[_S_STATE] = st
    state[_S_T] = tt
    counts[1] = n_points
    return k


@numba.njit(cache=True, nogil=True)
def _encode(t, x, y, p, height, atis, carry, out):
    """Write events (t non-decreasing, ≥ ``carry[0]``, the time of the last event written) into ``out`` as
    Event Stream DVS or ATIS bytes; returns the bytes written.

    ``out`` needs ``5 * len(t) + (t[-1] - carry[0]) // 63 + 1`` bytes (overflow bytes cover gaps longer than a delta).
    """
    k = 0
    prev = carry[0]
    for i in range(t.shape[0]):
        d = t[i] - prev
        prev = t[i]
        if atis:
            while d > 62:
                step = min(d // 63, 3)
                out[k] = 0xFC | step
                d -= 63 * step
                k += 1
            out[k] = (d << 2) | ((1 if p[i] > 0 else 0) << 1)
        else:
            while d > 126:
                out[k] = 0xFF
                d -= 127
                k += 1
            out[k] = (d << 1) | (1 if p[i] > 0 else 0)
        yy = height - 1 - np.int64(y[i])
        out[k + 1] = x[i] & 0xFF
        out[k + 2] = x[i] >> 8
        out[k + 3] = yy & 0xFF
        out[k + 4] = yy >> 8
        k += 5
    carry[0] = prev
    return k


class EventStreamEncoder:
    """Writes an Event Stream 2.0 file (type DVS or ATIS), part after part: tests and benches.

    :meth:`header` first, then :meth:`encode` for each part (times ≥ 0, never going back).
    """

    def __init__(self, width: int, height: int, *, atis: bool = False):
        self.width, self.height, self.atis = int(width), int(height), bool(atis)
        self._carry = np.zeros(1, np.int64)

    def header(self) -> bytes:
        return (MAGIC + bytes([2, 0, 0, TYPE_ATIS if self.atis else TYPE_DVS])
                + self.width.to_bytes(2, "little") + self.height.to_bytes(2, "little"))

    def encode(self, events: Events) -> bytes:
        t = np.ascontiguousarray(events.t, np.int64)
        if len(t) == 0:
            return b""
        if int(t[0]) < int(self._carry[0]):
            raise ValueError("Event Stream times start at 0 and never go back")
        out = np.empty(5 * len(t) + (int(t[-1]) - int(self._carry[0])) // 63 + 1, np.uint8)
        n = _encode(t, np.ascontiguousarray(events.x), np.ascontiguousarray(events.y),
                    np.ascontiguousarray(events.p), self.height, self.atis, self._carry, out)
        return out[:n].tobytes()


def encode_event_stream(events: Events, *, atis: bool = False) -> bytes:
    """A whole Event Stream file of ``events`` (see :class:`EventStreamEncoder`)."""
    enc = EventStreamEncoder(events.width, events.height, atis=atis)
    return enc.header() + enc.encode(events)


@register_reader
class EventStreamReader(Reader):
    """Event Stream 2.x ``.es`` files of type DVS or ATIS (change detections).

    Parameters
    ----------
    path : path-like
        The file.
    repair : bool
        Drop events that break the event model (and an incomplete last event) instead of raising.
    chunk_events : int
        Upper bound on events per chunk (the reader decodes ``5 * chunk_events`` bytes at a time).
    """

    format = "event-stream"
    extensions = (".es",)
    description = "Event Stream 2.x (.es), DVS and ATIS types"
    has_magic = True

    def __init__(self, path, *, repair: bool = False, chunk_events: int = MAX_CHUNK_EVENTS):
        super().__init__(path, repair=repair)
        self.chunk_events = max(1, int(chunk_events))
        with open(self.path, "rb") as f:
            head = f.read(HEADER_BYTES)
        if not head.startswith(MAGIC):
            raise self.error("not an Event Stream file (no 'Event Stream' signature)", offset=0)
        if len(head) < 16:
            raise self.error("header ends before the stream type byte; truncated file", offset=len(head))
        major, minor, patch, etype = head[12], head[13], head[14], head[15]
        if major != 2:
            raise self.error(f"Event Stream version {major}.{minor}.{patch} is not supported (only 2.x)", offset=12)
        if etype not in (TYPE_DVS, TYPE_ATIS):
            name = _TYPE_NAMES.get(etype, f"unknown ({etype})")
            raise self.error(
                f"Event Stream type {name} holds no polarity events; only DVS and ATIS files are read", offset=15
            )
        if len(head) < HEADER_BYTES:
            raise self.error("header ends before the sensor size; truncated file", offset=len(head))
        w = int.from_bytes(head[16:18], "little")
        h = int.from_bytes(head[18:20], "little")
        self.atis = etype == TYPE_ATIS
        meta = {"version": f"{major}.{minor}.{patch}", "type": _TYPE_NAMES[etype]}
        self.info = StreamInfo(str(self.path), self.format, w, h, ["events"], meta)

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        return head.startswith(MAGIC)

    # seeking: a token is an event's first byte near a window start, with the time before it --------------
    def resume_at(self, token: int) -> None:
        offset, t_base = token_place(token)
        size = self.file_stat.st_size
        if int(token) < 0 or not HEADER_BYTES <= offset < size:
            raise self.error(f"seek point {int(token)} (byte {offset}) lies outside the {size}-byte file")
        self._start = (offset, t_base)

    def _chunks(self) -> Iterator[RecordingChunk]:
        w, h = self.width, self.height
        state = np.zeros(_STATE_SLOTS, np.int64)
        state[_S_CAND] = state[_S_WINDOW] = state[_S_LAST] = -1
        counts = np.zeros(2, np.int64)
        step = 5 * self.chunk_events
        base, state[_S_T] = getattr(self, "_start", (HEADER_BYTES, 0))
        with open(self.path, "rb") as f:
            f.seek(base)
            while True:
                b = f.read(step)
                if not b:
                    break
                buf = np.frombuffer(b, np.uint8)
                n = len(b) // 5 + 1
                t = np.empty(n, np.int64)
                x = np.empty(n, np.uint16)
                y = np.empty(n, np.uint16)
                p = np.empty(n, np.int8)
                offs = np.empty(n, np.int64)
                points = np.empty((len(b) // SEEK_WINDOW_BYTES + 2, 2), np.int64)
                k = _decode(buf, base, self.atis, h, state, (t, x, y, p), offs, counts, points)
                base += len(b)
                if k:
                    pts = points[: counts[1]]
                    yield RecordingChunk(Events(t[:k], x[:k], y[:k], p[:k], w, h),
                                         extra={"byte_offset": int(offs[0]), "offsets": offs[:k],
                                                "resume_points": (pts[:, 0].copy(), pts[:, 1].copy())})
        self.info.metadata["exposure_events_skipped"] = int(counts[0])
        if state[_S_STATE] != 0:
            if not self.repair:
                raise self.error("file ends inside an event; truncated file", offset=int(state[_S_START]))
            self.repaired["truncated event"] = self.repaired.get("truncated event", 0) + 1

    def _raise_at(self, chunk: RecordingChunk, reason: str, index: int):
        # events have variable length: point at the event's own first byte
        offs = chunk.extra.get("offsets")
        if offs is not None:
            ev = chunk.events
            detail = (f"{reason} (t={int(ev.t[index])} us, x={int(ev.x[index])}, y={int(ev.y[index])}, "
                      f"sensor {ev.width}x{ev.height}); use --repair to drop such events")
            raise self.error(detail, offset=int(offs[index]))
        super()._raise_at(chunk, reason, index)
