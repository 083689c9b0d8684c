"""Playing a recording through a pipeline for a viewer: seek, step, advance in stream time.

:class:`Playback` is the Qt-free model behind the GUI's player (and its
headless screenshot). It runs the :class:`~evsort.inspection.runner.Runner` a
*look-ahead* in front of the displayed time, so that objects — which a tracker
hands on only once they have left the view — are known while they are still on
screen. Packets wait in a buffer until the display reaches their end; then their
filtered events go into a :class:`~evsort.inspection.render.FrameAccumulator`.

Readers stream forward, so a seek re-opens the recording: at the latest point
of its :class:`~evsort.inspection.seek_index.SeekIndex` before the target (a
file table, or points gathered while reading), else at the start, and skips
the chunks before the target (less a warm-up span for the stages' memory). Any
change of the pipeline is followed by a seek to the displayed time: buffered
packets were processed with the old settings, and the picture must show the
new ones at once.

A *live* stream (one with ``live = True``, e.g. a
:class:`~evsort.inspection.live_feed.LiveFeed`) is opened once and never read
again: there is no look-ahead and no seeking; :meth:`Playback.advance_live`
processes what has arrived and shows the newest time; a pipeline edit starts a
fresh runner on the continuing stream.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from .errors import EvsortError
from .events import RecordingChunk
from .objects import ObjectSample
from .pipeline import Pipeline
from .render import FrameAccumulator
from .runner import Runner
from .seek_index import SeekIndex

__all__ = ["Playback", "MeterSnapshot"]

#: Events before a seek target the stages see again, so filters and tracker are warm at the target.
WARMUP_US = 50_000


@dataclass
class MeterSnapshot:
    """Cumulative event counts per stage at a processed time (rates come from two snapshots)."""

    t_us: int
    #: ``(stage id, kind, events in, events out)``; the first row is the source.
    rows: list[tuple[str, str, int, int]] = field(default_factory=list)
    samples: int = 0


class Playback:
    """A recording played through a pipeline, with a display time that moves forward or jumps.

    Parameters
    ----------
    open_reader : callable
        Returns a fresh reader of the recording (``chunks()`` and ``info``); called on every seek.
    pipeline : Pipeline
        The stages; edits are made by the caller between calls (see :meth:`changed`).
    accumulation_us : int
        Span of the event frame.
    lookahead_us : int
        How far processing runs ahead of the display.
    seek_index : SeekIndex, optional
        Seek points (shared with a background reader that fills it); default: the file's table, else
        an index filled as this playback reads.
    """

    def __init__(self, open_reader: Callable[[], object], pipeline: Pipeline, *, accumulation_us: int = 10_000,
                 lookahead_us: int = 250_000, seek_index: SeekIndex | None = None):
        self.open_reader = open_reader
        self.pipeline = pipeline
        self.lookahead_us = int(lookahead_us)
        reader = open_reader()
        #: the live stream (None: a recording, re-opened on every seek)
        self.live_feed = reader if getattr(reader, "live", False) else None
        try:
            info = reader.info
            self.width, self.height = int(info.width), int(info.height)
            self.path = str(info.path)
            self.has_frames = "frames" in (info.streams or [])
            self.info = info
            self.seek_index = seek_index if seek_index is not None else SeekIndex.for_reader(reader)
        finally:
            if self.live_feed is None:
                _close(reader)
        if self.live_feed is not None:
            self.lookahead_us = 0  # objects are shown as the tracker hands them on
            self._live_chunks = self.live_feed.chunks()
        self.accumulator = FrameAccumulator(self.width, self.height, accumulation_us)
        #: First event time of the recording (None until the first packet was read).
        self.t_first: int | None = None
        if self.seek_index.source == "table" and len(self.seek_index):
            self.t_first = self.seek_index.points()[0][0].item()  # the first event packet's start
        self._t_last_seen: int | None = None  # latest event time read so far (skipped chunks included)
        #: Displayed time: the accumulator holds what happened up to here.
        self.t_display: int | None = None
        self.error: str | None = None
        self._new_samples: list[ObjectSample] = []
        self._new_decisions: list[tuple] = []
        self._raw_window: deque = deque()  # (t_end, raw event times) of displayed packets
        #: chunks the readers delivered so far (a seek that used the index reads few)
        self.chunks_read = 0
        self.resumed_from: tuple[int, int] | None = None
        self.restart(None)

    # running -----------------------------------------------------------------------
    @property
    def live(self) -> bool:
        return self.live_feed is not None

    def _live_from(self) -> Iterator[RecordingChunk]:
        """The live stream's chunks from here on; closing this generator leaves the stream open (edits restart)."""
        self.resumed_from = None
        for chunk in self._live_chunks:
            ev = chunk.events
            self.chunks_read += 1
            if len(ev):
                if self.t_first is None:
                    self.t_first = int(ev.t[0])
                self._t_last_seen = int(ev.t[-1])
            yield chunk

    def _chunks_from(self, t_skip: int | None) -> Iterator[RecordingChunk]:
        if self.live_feed is not None:
            yield from self._live_from()
            return
        reader = self.open_reader()
        index = self.seek_index
        # the seek point this run started from (None: the start); tests and benches read it
        self.resumed_from = None
        if t_skip is not None:
            point = index.point_before(t_skip)
            if point is not None and self.t_first is not None and hasattr(reader, "resume_at"):
                reader.resume_at(point[1])
                self.resumed_from = point
        try:
            for chunk in reader.chunks():
                ev = chunk.events
                index.add_from_chunk(reader, chunk)
                self.chunks_read += 1
                if self.t_first is None and len(ev):
                    self.t_first = int(ev.t[0])
                if len(ev):
                    self._t_last_seen = int(ev.t[-1])
                if t_skip is not None and len(ev) and int(ev.t[-1]) < t_skip:
                    continue
                if t_skip is not None and len(ev) and int(ev.t[0]) < t_skip:
                    chunk = RecordingChunk(
                        ev.time_slice(t_skip, None), chunk.frames, chunk.imu, chunk.triggers, chunk.extra
                    )
                yield chunk
        finally:
            _close(reader)

    def restart(self, t_target: int | None) -> None:
        """Start processing anew so that the display can show ``t_target`` (None: the beginning; live: now)."""
        self._end_run()
        self.pipeline.reset()
        self.runner = Runner(self.pipeline, counts=True)
        t_skip = None if t_target is None else t_target - self.accumulator.accumulation_us - WARMUP_US
        if t_skip is not None and self.t_first is not None and t_skip <= self.t_first:
            t_skip = None
        # with the reader's info, so stages see the recording's name (e.g. to find its ground truth beside it)
        self._results = self.runner.run(_Source(self.info, self._chunks_from(t_skip)))
        self._buffer: deque = deque()
        #: Events of the buffer's first packet up to this time are on screen already (None: none).
        self._head_shown_to: int | None = None
        self._raw_window.clear()
        self.accumulator.clear()
        self.t_processed: int | None = None
        self.exhausted = False
        self.error = None
        self.t_display = None  # set by the next advance (to the target, or the end when the target is past it)

    def _pull(self) -> bool:
        """Process one more packet into the buffer; False at the end of the stream or on an error."""
        if self.exhausted:
            return False
        try:
            res = next(self._results)
        except StopIteration:
            self.exhausted = True
            return False
        except EvsortError as e:
            self.error = str(e)
            self.exhausted = True
            return False
        except Exception as e:  # a reader's bug: report it, keep the player usable (seek, other settings)
            self.error = f"{type(e).__name__}: {e}"
            self.exhausted = True
            return False
        if res.samples:
            self._new_samples.extend(res.samples)
        if res.decisions:
            # each decision with the sample it was made on (same packet, same tracker id)
            by_id = {smp.object_id: smp for smp in res.samples}
            self._new_decisions.extend((by_id.get(d.object_id), d) for d in res.decisions)
        if res.raw is not None:
            self.t_processed = res.raw.t_end
            self._buffer.append(res)
        return True

    def _show(self, res) -> None:
        pkt = res.packet
        raw = res.raw
        if pkt is not None:
            ev = pkt.events
            if self._head_shown_to is not None:  # its first part is on screen already
                ev = ev.time_slice(self._head_shown_to + 1, None)
            self.accumulator.add(ev, t_now=raw.t_end - 1)
            fr = raw.frames
            if fr is not None and len(fr):
                self.accumulator.add_frame(fr.images[-1], int(fr.t[-1]))
        if len(raw.events):
            self._raw_window.append((raw.t_end, raw.events.t))
        self._head_shown_to = None

    def advance_to(self, t_us: int | None, *, deadline_s: float | None = None) -> int | None:
        """Move the display to ``t_us`` (processing up to the look-ahead past it); return the time reached.

        With ``deadline_s`` (a :func:`time.perf_counter` value) processing stops
        at the deadline and the display only goes as far as what is processed.
        """
        if t_us is None:
            if self.t_processed is None and not self._pull():
                return self.t_display
            t_us = self._buffer[0].raw.t_end - 1 if self._buffer else self.t_processed
            if t_us is None:  # (a pull that succeeded has processed a packet)
                return self.t_display
        while not self.exhausted and (self.t_processed is None or self.t_processed < t_us + self.lookahead_us):
            if not self._pull():
                break
            if deadline_s is not None and time.perf_counter() > deadline_s:
                break
        if self.t_processed is not None:  # never show past what is processed (nor past the end)
            t_us = min(t_us, self.t_processed - 1)
        buf = self._buffer
        while buf and buf[0].raw.t_end <= t_us + 1:
            self._show(buf.popleft())
        if buf and buf[0].raw.t_start <= t_us and buf[0].packet is not None:
            # the display stops inside a packet (a seek, real-time play): show its events up to t_us
            lo = None if self._head_shown_to is None else self._head_shown_to + 1
            if lo is None or t_us >= lo:
                self.accumulator.add(buf[0].packet.events.time_slice(lo, t_us + 1), t_now=t_us)
                self._head_shown_to = t_us
        if self.t_display is None or t_us > self.t_display:
            self.t_display = t_us
        self.accumulator.set_time(self.t_display)
        return self.t_display

    def step(self) -> int | None:
        """Show exactly one more packet; return the new display time."""
        if not self._buffer:
            self._pull()
        if not self._buffer:
            return self.t_display
        return self.advance_to(self._buffer[0].raw.t_end - 1)

    def seek(self, t_us: int, *, lookahead: bool = True) -> int | None:
        """Jump to ``t_us`` (backwards or forwards) and show it.

        With ``lookahead=False`` processing stops as soon as the target can be
        shown (a responsive seek); :meth:`fill_lookahead` catches up later.
        """
        t_us = int(t_us)
        if self.live_feed is not None:  # a live stream has no past to go back to, nor a future to skip to
            return self.t_display
        if self.t_display is not None and self.t_processed is not None and self.t_display <= t_us <= self.t_processed:
            return self.advance_to(t_us)  # already processed ahead: keep going
        self.restart(t_us)
        ahead = self.lookahead_us
        if not lookahead:
            self.lookahead_us = 1
        try:
            t = self.advance_to(t_us)
            if (self.exhausted and self.t_processed is None and self._t_last_seen is not None
                    and t_us > self._t_last_seen):
                # past the end: everything was skipped; show the recording's last moment instead
                self.restart(self._t_last_seen)
                t = self.advance_to(self._t_last_seen)
        finally:
            self.lookahead_us = ahead
        return t

    def advance_live(self, *, deadline_s: float | None = None) -> int | None:
        """Process what the live stream has delivered (until ``deadline_s``) and show its newest time."""
        feed = self.live_feed
        while not self.exhausted and (feed.pending() or feed.ended):
            if not self._pull():
                break
            if deadline_s is not None and time.perf_counter() > deadline_s:
                break
        if self.t_processed is None:
            return self.t_display
        return self.advance_to(self.t_processed - 1)

    def live_behind_us(self) -> int | None:
        """How far the display is behind the newest event that arrived (stream µs), live streams only."""
        feed = self.live_feed
        t_in = feed.stream_time_received() if feed is not None else None
        if t_in is None or self.t_display is None:
            return None
        return max(0, t_in - self.t_display)

    def lookahead_missing(self) -> bool:
        """Whether processing is less than the look-ahead in front of the display (after a quick seek)."""
        if self.exhausted or self.t_display is None:
            return False
        return self.t_processed is None or self.t_processed < self.t_display + self.lookahead_us

    def fill_lookahead(self, *, deadline_s: float | None = None) -> None:
        """Process on to the look-ahead in front of the displayed time (the display stays)."""
        if self.t_display is not None:
            self.advance_to(self.t_display, deadline_s=deadline_s)

    def changed(self) -> None:
        """The pipeline was edited: show the displayed time again, processed with the new settings.

        Live: a fresh runner goes on with the stream (what the old one had buffered is not shown again).
        """
        if self.live_feed is not None:
            self.restart(None)
            return
        t = self.t_display
        self.restart(t)
        if t is not None:
            self.advance_to(t)

    def _end_run(self) -> None:
        results = getattr(self, "_results", None)
        if results is not None:
            results.close()
            self._results = iter(())

    def close(self) -> None:
        """Close the reader of the current run (and a live stream), in the calling thread.

        Call it from the thread that ran the playback: some readers (SQLite
        bags) must be closed in the thread that opened them, which garbage
        collection in another thread would not do.
        """
        self._end_run()
        if self.live_feed is not None:
            self._live_chunks.close()
            self.live_feed.close()

    @property
    def ended(self) -> bool:
        return self.exhausted and not self._buffer

    # reading results -----------------------------------------------------------------
    def take_samples(self) -> list[ObjectSample]:
        """Objects the tracker handed on since the last call."""
        out, self._new_samples = self._new_samples, []
        return out

    def take_decisions(self) -> list[tuple]:
        """``(sample or None, Decision)`` pairs the classifier and sorter made since the last call."""
        out, self._new_decisions = self._new_decisions, []
        return out

    def sorter_geometry(self) -> list[dict]:
        """Ejection lines of the enabled sorter stages, in sensor pixels, for drawing.

        One dict per stage: ``p0``, ``p1`` (line end points), ``nozzles`` (``(n, 2)``
        nozzle centres), ``pulse_us`` (how long a valve stays open).
        """
        out = []
        for step in self.pipeline.enabled_steps():
            line = getattr(step.stage, "line", None)
            if line is None or not hasattr(line, "p0") or not hasattr(line, "direction"):
                continue
            ux, uy = line.direction
            along = line.offset_px + line.pitch_px * np.arange(line.nozzles)
            nozzles = np.column_stack([line.p0[0] + ux * along, line.p0[1] + uy * along])
            pulse = getattr(getattr(step.stage, "config", None), "pulse_us", 0)
            out.append({"id": step.id, "p0": tuple(line.p0), "p1": tuple(line.p1), "nozzles": nozzles,
                        "pulse_us": int(pulse or 0)})
        return out

    def raw_events_in_window(self) -> int:
        """Raw (unfiltered) events of the displayed accumulation window."""
        if self.t_display is None:
            return 0
        t_min = self.t_display - self.accumulator.accumulation_us  # the same window as the picture: (t_min, t_display]
        w = self._raw_window
        while w and w[0][0] <= t_min + 1:
            w.popleft()
        n = 0
        for _, t in w:
            n += t.shape[0] - int(np.searchsorted(t, t_min + 1, "left")) if t[0] <= t_min else t.shape[0]
        if self._head_shown_to is not None and self._buffer:  # the part of the next packet on screen
            t = self._buffer[0].raw.events.t
            n += int(np.searchsorted(t, self.t_display, "right")) - int(np.searchsorted(t, t_min + 1, "left"))
        return n

    def meters(self) -> MeterSnapshot:
        """Events in and out of every stage so far (processed, not displayed, time)."""
        rows = []
        for m in self.runner.stats.meters:
            if m.id == "(runner)":
                continue
            if m.id == "(source)":
                rows.append((m.id, m.kind, m.events_out, m.events_out))
            else:
                rows.append((m.id, m.kind, m.events_in, m.events_out))
        return MeterSnapshot(self.t_processed or 0, rows, self.runner.stats.samples)

    def hot_pixels(self) -> np.ndarray | None:
        """``(n, 2)`` ``[x, y]`` of the hot pixels the enabled hot-pixel stages drop (None: no such stage)."""
        out = []
        for s in self.pipeline.enabled_steps():
            mask = getattr(s.stage, "mask", None)
            if mask is not None and hasattr(mask, "pixels"):
                out.append(mask.pixels)
        if not out:
            return None
        return np.concatenate(out)


class _Source:
    """A stream for the runner: the recording's info and the chunks of one run."""

    def __init__(self, info, chunks: Iterator[RecordingChunk]):
        self.info = info
        self._chunks = chunks

    def chunks(self) -> Iterator[RecordingChunk]:
        return self._chunks


def _close(reader) -> None:
    close = getattr(reader, "close", None)
    if close is not None:
        close()
