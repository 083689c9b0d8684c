"""The processing thread: plays a recording through the pipeline and hands rendered views to the UI.

The UI thread never reads a file or runs a stage. It posts commands (play,
pause, step, seek, speed, pipeline edits) to :class:`PlayerThread`; the thread
applies them between packets — so a stage is never edited while it processes —
and sends back a :class:`ViewFrame` at most ``fps`` times a second, and only
when the UI has drawn the previous one (no queue of stale pictures builds up).
A picture the UI was too busy to take is dropped, not queued; on a live
stream the thread counts those and how far the display is behind the stream,
and every frame carries them (:attr:`ViewFrame.live`) for the status bar.
"""

from __future__ import annotations

import os
import queue
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from PySide6.QtCore import QThread, Signal

from evsort.inspection.errors import EvsortError
from evsort.inspection.io import open_recording
from evsort.inspection.playback import MeterSnapshot, Playback

from .frame_image import to_rgb32

__all__ = ["ViewFrame", "PlayerThread", "ScanThread", "MIN_SPEED", "MAX_SPEED", "UI_CHUNK_EVENTS", "open_for_ui"]

MIN_SPEED = 0.01
MAX_SPEED = 10.0
#: Events per chunk of the readers the window's threads use: what a thread does per chunk between giving the
#: interpreter lock back (building the chunk's columns, binning them) stays short, and a chunk is at most a
#: few MB. Measured with `evsort bench gui` on a loaded 2-core machine: the UI thread's longest wait for the
#: lock 50-198 ms with 1 M-event chunks, 12-52 ms with 64 k (docs/benchmarks.md).
UI_CHUNK_EVENTS = 1 << 16
#: Niceness the player and the timeline scan add to their own thread (Linux keeps one per thread). With two
#: busy workers on a 2-core machine the UI thread, woken every few ms by timers and input, otherwise waits
#: for a core behind them (`bench gui`'s ``stall_cpu_wait_*``); a lower weight lets it in first. The player
#: only a little (it makes the pictures; it still outweighs niced background jobs), the scan most.
#: The interpreter lock is no inversion risk: a UI thread waiting for it sleeps, so the holder gets the core.
PLAYER_NICE = 3
SCAN_NICE = 10


def lower_thread_priority(step: int) -> None:
    """Add ``step`` to the calling thread's niceness (Linux only: elsewhere it would change the whole process)."""
    if step <= 0 or not sys.platform.startswith("linux"):
        return
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + int(step)))
    except OSError:  # a sandbox that forbids it: run at the process's priority
        pass


def open_for_ui(path, format: str | None = None):
    """Open a recording for a thread of the window: chunks of at most :data:`UI_CHUNK_EVENTS` events."""
    reader = open_recording(path, format)
    for name in ("chunk_events", "chunk_records"):  # AEDAT 2.0 counts records
        if getattr(reader, name, 0) > UI_CHUNK_EVENTS:
            setattr(reader, name, UI_CHUNK_EVENTS)
    return reader


@dataclass
class ViewFrame:
    """One picture of the player and the facts shown around it."""

    t_us: int | None
    t_first: int | None
    mode: str
    image: np.ndarray
    events_shown: int
    events_raw: int
    playing: bool
    ended: bool
    meters: MeterSnapshot
    samples: list = field(default_factory=list)
    hot_pixels: np.ndarray | None = None
    error: str | None = None
    #: ``(sample, Decision)`` pairs made since the previous frame
    decisions: list = field(default_factory=list)
    #: ejection lines and nozzle bars of the enabled sorters (:meth:`Playback.sorter_geometry`)
    sorters: list = field(default_factory=list)
    #: live streams only: ``url``, ``received`` (events), ``behind_ms`` (display behind the newest
    #: event that arrived), ``queued`` (chunks waiting), ``dropped_frames`` (pictures the UI was too
    #: busy to take), ``ended_by`` (None while the stream runs), ``after_close`` (batches dv-processing's
    #: reader still handed on after it said the connection was closed: ending there would have lost them)
    live: dict | None = None
    #: ``image`` as the view draws it (:func:`~evsort.app.gui.frame_image.to_rgb32`), made in this thread
    rgb32: np.ndarray | None = None


class PlayerThread(QThread):
    """Owns the :class:`Playback`; everything touching the pipeline's stages happens here."""

    frame_ready = Signal(object)  # ViewFrame
    edit_done = Signal(object, object)  # (tag, error message or None)
    failed = Signal(str)

    def __init__(self, playback: Playback, *, fps: float = 30.0, parent=None):
        super().__init__(parent)
        self.playback = playback
        self.fps = fps
        self.mode = "events"
        self.speed = 1.0
        self.playing = False
        self._commands: queue.Queue = queue.Queue()
        self._drawn = threading.Event()
        self._drawn.set()
        self._stop = False
        self._dirty = True
        #: pictures due while the UI was still drawing the previous one (not sent: the view skips them)
        self.dropped_frames = 0
        if playback.live:
            self.playing = True  # a live stream runs from the start, it cannot wait

    # called from the UI thread --------------------------------------------------------
    def post(self, name: str, *args) -> None:
        self._commands.put((name, args))

    def play(self) -> None:
        self.post("play")

    def pause(self) -> None:
        self.post("pause")

    def step(self) -> None:
        self.post("step")

    def seek(self, t_us: int) -> None:
        self.post("seek", int(t_us))

    def set_speed(self, speed: float) -> None:
        self.post("speed", float(speed))

    def set_mode(self, mode: str) -> None:
        self.post("mode", mode)

    def set_accumulation(self, us: int) -> None:
        self.post("accumulation", int(us))

    def edit(self, fn: Callable, tag=None) -> None:
        """Run ``fn(pipeline)`` between packets, then show the displayed time again with the change."""
        self.post("edit", fn, tag)

    def call(self, fn: Callable) -> None:
        """Run ``fn(playback)`` in this thread (no re-processing)."""
        self.post("call", fn)

    def drawn(self) -> None:
        """The UI has drawn the last frame; the next one may come."""
        self._drawn.set()

    def stop(self) -> None:
        self._stop = True
        feed = self.playback.live_feed
        if feed is not None:  # the thread may wait for the network: end the stream so that it returns
            feed.stop()
        self._commands.put(("noop", ()))
        self.wait(5000)

    # the thread ---------------------------------------------------------------------------
    def _apply(self, name: str, args: tuple) -> None:
        pb = self.playback
        if pb.live and name in ("step", "seek"):
            return  # a live stream cannot be stepped or sought
        if name == "play":
            if pb.ended and not pb.live:
                pb.restart(None)
            self.playing = True
            self._last_wall = time.perf_counter()
        elif name == "pause":
            self.playing = False
        elif name == "step":
            self.playing = False
            pb.step()
        elif name == "seek":
            # show the target first; the look-ahead (objects still on screen) follows between commands
            pb.seek(args[0], lookahead=False)
            self._last_wall = time.perf_counter()
        elif name == "speed":
            self.speed = min(MAX_SPEED, max(MIN_SPEED, args[0]))
        elif name == "mode":
            self.mode = args[0]
        elif name == "accumulation":
            pb.accumulator.set_accumulation(args[0])
            pb.changed()
        elif name == "edit":
            fn, tag = args
            try:
                fn(pb.pipeline)
            except EvsortError as e:
                self.edit_done.emit(tag, str(e))
            else:
                pb.changed()
                self.edit_done.emit(tag, pb.error)
        elif name == "call":
            args[0](pb)
        self._dirty = True

    def _frame(self) -> ViewFrame:
        pb = self.playback
        acc = pb.accumulator
        image = acc.render(self.mode)
        return ViewFrame(
            t_us=pb.t_display, t_first=pb.t_first, mode=self.mode, image=image, rgb32=to_rgb32(image),
            events_shown=acc.window_count(),
            events_raw=pb.raw_events_in_window(), playing=self.playing, ended=pb.ended, meters=pb.meters(),
            samples=pb.take_samples(), hot_pixels=pb.hot_pixels(), error=pb.error,
            decisions=pb.take_decisions(), sorters=pb.sorter_geometry(), live=self._live_facts(),
        )

    def _live_facts(self) -> dict | None:
        pb = self.playback
        feed = pb.live_feed
        if feed is None:
            return None
        behind = pb.live_behind_us()
        return {"url": str(pb.info.path), "received": feed.received_events, "queued": feed.pending(),
                "behind_ms": None if behind is None else behind / 1000.0, "dropped_frames": self.dropped_frames,
                "ended_by": feed.ended_by if pb.ended else None,
                "after_close": getattr(getattr(feed, "source", None), "batches_after_close", 0)}

    def run(self) -> None:  # noqa: D401 - QThread entry point
        lower_thread_priority(PLAYER_NICE)
        pb = self.playback
        period = 1.0 / self.fps
        self._last_wall = time.perf_counter()
        last_emit = last_drop = 0.0
        try:
            pb.advance_to(None)
            while not self._stop:
                timeout = 0.002 if self.playing else 0.05
                try:
                    name, args = self._commands.get(timeout=timeout)
                    self._apply(name, args)
                    while True:  # take every waiting command before drawing
                        name, args = self._commands.get_nowait()
                        self._apply(name, args)
                except queue.Empty:
                    pass
                if self._stop:
                    break
                if not self.playing and pb.lookahead_missing() and self._drawn.is_set() and not self._dirty:
                    # after a quick seek: catch up on the look-ahead in slices, so commands are not held up
                    pb.fill_lookahead(deadline_s=time.perf_counter() + 0.02)
                    self._dirty = True
                if self.playing and pb.live:
                    pb.advance_live(deadline_s=time.perf_counter() + 0.8 * period)
                    self._dirty = True
                    if pb.ended or pb.error:
                        self.playing = False
                elif self.playing:
                    now = time.perf_counter()
                    dt = now - self._last_wall
                    self._last_wall = now
                    t = pb.t_display if pb.t_display is not None else (pb.t_first or 0)
                    pb.advance_to(int(t + dt * self.speed * 1e6), deadline_s=now + 0.8 * period)
                    self._dirty = True
                    if pb.ended or pb.error:
                        self.playing = False
                now = time.perf_counter()
                if pb.live and self._dirty and not self._drawn.is_set() and now - max(last_emit, last_drop) >= period:
                    self.dropped_frames += 1  # the UI is still drawing: this picture is skipped
                    last_drop = now
                if self._dirty and self._drawn.is_set() and (now - last_emit >= period or not self.playing):
                    self._drawn.clear()
                    self._dirty = False
                    last_emit = now
                    self.frame_ready.emit(self._frame())
        except Exception as e:  # a broken reader or stage: tell the UI, keep the window alive
            self.playing = False
            msg = str(e) if isinstance(e, EvsortError) else f"{type(e).__name__}: {e}"
            self.failed.emit(msg)
        finally:
            try:
                pb.close()  # here, in the thread that opened the reader
            except Exception:  # closing a broken reader must not hide the error reported above
                pass


class ScanThread(QThread):
    """Reads the recording once for the timeline: first/last time and event rate per bin."""

    scanned = Signal(object)  # dict(t_first, t_last, bin_us, counts, events, frames)
    progress = Signal(object)  # the same dict for the part read so far (long files fill the timeline as they go)
    failed = Signal(str)

    PROGRESS_S = 1.0
    #: pause after each chunk while :attr:`busy` says the player plays: the scan then leaves the interpreter
    #: lock and the cores to the player and the window (a 64 k-event chunk takes ~5-15 ms to read and bin,
    #: so the scan still runs several times faster than a 2 M events/s recording plays)
    YIELD_S = 0.01

    def __init__(self, open_reader: Callable[[], object], bin_us: int = 1000, parent=None, seek_index=None,
                 busy: Callable[[], bool] | None = None):
        super().__init__(parent)
        self.open_reader = open_reader
        self.bin_us = int(bin_us)
        #: the player's seek points, filled here for formats without a table (one read serves both)
        self.seek_index = seek_index
        #: True while the player plays (then the scan yields between chunks)
        self.busy = busy
        self._stop = False

    def stop(self) -> None:
        self._stop = True
        self.wait(5000)

    def run(self) -> None:
        lower_thread_priority(SCAN_NICE)
        try:
            reader = self.open_reader()
            counts = np.zeros(0, np.int64)
            t_first = t_last = None
            total = frames = 0
            last_progress = time.perf_counter()
            try:
                for chunk in reader.chunks():
                    if self._stop:
                        return
                    if self.busy is not None and self.busy():
                        time.sleep(self.YIELD_S)
                    if self.seek_index is not None:
                        self.seek_index.add_from_chunk(reader, chunk)
                    if chunk.frames is not None:
                        frames += len(chunk.frames)
                    ev = chunk.events
                    if not len(ev):
                        continue
                    if t_first is None:
                        t_first = int(ev.t[0])
                    t_last = int(ev.t[-1])
                    bins = (ev.t - t_first) // self.bin_us
                    c = np.bincount(bins)
                    if c.shape[0] > counts.shape[0]:
                        counts = np.concatenate([counts, np.zeros(c.shape[0] - counts.shape[0], np.int64)])
                    counts[: c.shape[0]] += c
                    total += len(ev)
                    now = time.perf_counter()
                    if now - last_progress > self.PROGRESS_S:
                        last_progress = now
                        self.progress.emit(
                            dict(
                                t_first=t_first,
                                t_last=t_last,
                                bin_us=self.bin_us,
                                counts=counts.copy(),
                                events=total,
                                frames=frames,
                            )
                        )
            finally:
                close = getattr(reader, "close", None)
                if close:
                    close()
            if self.seek_index is not None:
                self.seek_index.complete = True
            self.scanned.emit(
                dict(t_first=t_first, t_last=t_last, bin_us=self.bin_us, counts=counts, events=total, frames=frames)
            )
        except Exception as e:
            self.failed.emit(str(e) if isinstance(e, EvsortError) else f"{type(e).__name__}: {e}")
