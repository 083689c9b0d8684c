"""Cutting a stream of recording chunks into pipeline packets.

A packet covers the half-open time span ``[t_start, t_end)``. Packets by time lie
on a grid of ``span_us`` aligned to the first event's time rounded down; packets
by count hold ``count`` events plus any that share the last one's microsecond
(so that spans never overlap; the last packet may hold fewer). Frames, IMU
samples and triggers go with the packet whose span holds their timestamp.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Iterator

import numba
import numpy as np

from .events import Events, Frames, Imu, RecordingChunk, Triggers


@dataclass
class Packet:
    """Events of one time span, plus the side streams inside it."""

    events: Events
    t_start: int
    t_end: int
    frames: Frames | None = None
    imu: Imu | None = None
    triggers: Triggers | None = None
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.events)

    @property
    def span_us(self) -> int:
        return self.t_end - self.t_start

    def with_events(self, events: Events) -> "Packet":
        """The same span and side streams with other events (what a filter returns)."""
        return Packet(events, self.t_start, self.t_end, self.frames, self.imu, self.triggers, self.extra)


def _take(stream, t0, t1):
    """Split a side stream (Frames/Imu/Triggers) before t1: (inside, rest).

    Samples older than ``t0`` (from skipped empty spans) go with this packet, so none is lost.
    """
    if stream is None or len(stream) == 0:
        return None, None
    i0 = 0
    i1 = int(np.searchsorted(stream.t, t1, "left")) if t1 is not None else len(stream)
    if i1 <= i0:
        return None, stream
    return _slice(stream, i0, i1), (_slice(stream, i1, len(stream)) if i1 < len(stream) else None)


def _slice(s, a, b):
    if isinstance(s, Frames):
        return Frames(s.t[a:b], s.images[a:b], None if s.exposure_us is None else s.exposure_us[a:b])
    if isinstance(s, Imu):
        return Imu(s.t[a:b], s.accel[a:b], s.gyro[a:b], None if s.temperature is None else s.temperature[a:b])
    return Triggers(s.t[a:b], s.kind[a:b])


def _cat(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return type(a).concatenate([a, b])


def packetize(
    chunks: Iterable[RecordingChunk],
    span_us: int | None = 500,
    count: int | None = None,
    *,
    emit_empty: bool = True,
    t_origin: int | None = None,
) -> Iterator[Packet]:
    """Re-cut ``chunks`` into packets of ``span_us`` µs (default) or of ``count`` events.

    Parameters
    ----------
    chunks : iterable of RecordingChunk
        A reader's :meth:`chunks` (time-sorted).
    span_us : int, optional
        Packet length in µs; ignored when ``count`` is given.
    count : int, optional
        Events per packet (more when events after the ``count``-th share its time).
    emit_empty : bool
        With time packets, also yield the empty packets of gaps so that stateful
        stages (trackers) see time pass.
    t_origin : int, optional
        Start of the time grid; default the first event's time rounded down to ``span_us``.
    """
    if count is not None:
        if count <= 0:
            raise ValueError("packet count must be positive")
        yield from _by_count(chunks, count)
        return
    if span_us is None or span_us <= 0:
        raise ValueError("packet span must be a positive number of microseconds")
    yield from _by_time(chunks, int(span_us), emit_empty, t_origin)


@numba.njit(cache=True, nogil=True)
def _packet_starts(t, t0, span):
    """Indices ``i > 0`` whose event lies in another cell of the grid ``t0 + k * span`` than event ``i - 1``.

    Two compares per event; the division runs only where a packet starts. (The numpy
    form — grid cell of every event, its diff, its non-zeros — made three passes and
    three temporaries, ~5 ns per event, as much as a correlation filter.)
    """
    n = t.shape[0]
    out = np.empty(max(n - 1, 0), np.int64)  # untouched pages cost nothing
    k = 0
    if n == 0:
        return out
    lo = t0 + ((t[0] - t0) // span) * span  # the current event's cell: [lo, lo + span)
    hi = lo + span
    for i in range(1, n):
        ti = t[i]
        if ti >= hi or ti < lo:
            out[k] = i
            k += 1
            lo = t0 + ((ti - t0) // span) * span
            hi = lo + span
    return out[:k]


def _by_time(chunks, span, emit_empty, t_origin):
    side = [None, None, None]  # frames, imu, triggers not yet emitted
    w = h = None
    t0 = None  # origin of the grid
    t_next = 0  # start of the first packet not yet emitted
    open_t = None  # start of the packet still open at the end of the last chunk
    open_parts: list[Events] = []

    def emit(p0, parts, last=False):
        nonlocal t_next
        if emit_empty and p0 > t_next:
            empty = Events.empty(w, h)
            for t in range(t_next, p0, span):  # gaps: trackers must see time pass
                yield _with_side(empty, t, t + span, side)
        pk = parts[0] if len(parts) == 1 else Events.concatenate(parts, w, h)
        yield _with_side(pk, p0, p0 + span, side, last)
        t_next = p0 + span

    for chunk in chunks:
        ev = chunk.events
        w, h = ev.width, ev.height
        if chunk.frames is not None or chunk.imu is not None or chunk.triggers is not None:
            side = [_cat(side[0], chunk.frames), _cat(side[1], chunk.imu), _cat(side[2], chunk.triggers)]
        if len(ev) == 0:
            continue
        if t0 is None:
            t0 = t_origin if t_origin is not None else (int(ev.t[0]) // span) * span
            t_next = t0
        # a packet starts where an event's grid cell changes (one compiled pass per chunk)
        bounds = np.concatenate(([0], _packet_starts(ev.t, t0, span), [len(ev)]))
        last = len(bounds) - 2
        for k in range(last + 1):
            a, z = int(bounds[k]), int(bounds[k + 1])
            p0 = t0 + ((int(ev.t[a]) - t0) // span) * span
            pk = ev[a:z]
            if open_t is not None and p0 != open_t:
                yield from emit(open_t, open_parts)
                open_t, open_parts = None, []
            if k == last:  # later chunks may still add to the chunk's last packet
                open_t = p0
                open_parts.append(pk)
            elif open_t is not None:
                open_parts.append(pk)
                yield from emit(p0, open_parts)
                open_t, open_parts = None, []
            else:
                yield from emit(p0, [pk])
    if open_t is not None:
        yield from emit(open_t, open_parts, last=True)


def _with_side(ev, t0, t1, side, last=False):
    if side[0] is None and side[1] is None and side[2] is None:
        return Packet(ev, t0, t1)
    parts = []
    for k in range(3):
        inside, rest = _take(side[k], t0, None if last else t1)
        side[k] = rest
        parts.append(inside)
    return Packet(ev, t0, t1, parts[0], parts[1], parts[2])


def _by_count(chunks, count):
    # A packet takes ``count`` events and then the events after them in the same
    # microsecond: cutting between two events of one time would give two packets
    # overlapping spans (each span is [first t, last t + 1)).
    buf: list[Events] = []
    n = 0
    last = 0  # time of the last event once the pending packet has its count
    side = [None, None, None]
    w = h = None
    for chunk in chunks:
        ev = chunk.events
        w, h = ev.width, ev.height
        side = [_cat(side[0], chunk.frames), _cat(side[1], chunk.imu), _cat(side[2], chunk.triggers)]
        while len(ev):
            if n >= count:
                k = int(np.searchsorted(ev.t, last, side="right"))
                if k:
                    buf.append(ev[:k])
                    ev = ev[k:]
                    n += k
                if not len(ev):
                    break  # the next chunk may go on in the same microsecond
                pk = Events.concatenate(buf, w, h)
                yield _with_side(pk, int(pk.t[0]), last + 1, side)
                buf, n = [], 0
                continue
            k = min(count - n, len(ev))
            buf.append(ev[:k])
            ev = ev[k:]
            n += k
            if n >= count:
                last = int(buf[-1].t[-1])
    if n:
        pk = Events.concatenate(buf, w, h)
        yield _with_side(pk, int(pk.t[0]), int(pk.t[-1]) + 1, side, last=True)
