"""How responsive the window stays while playing: event-loop stalls measured with a fast timer.

A 5 ms ``QTimer`` runs in the UI thread while the window plays a recording.
Each tick that comes late by more than the period shows how long the event loop
was blocked (drawing, handling a frame); the figures reported are the largest
and the 95th-percentile delay in ms. The UI thread's own time per frame
(``ui_frame_*``) is reported beside them: the rest of a stall is the worker
threads holding the interpreter lock, or other programs holding the cores.

To tell those apart on a loaded machine, every tick also reads the UI thread's
scheduler counters (``/proc/thread-self/schedstat``: time run, time waiting
for a core). Of an interval between ticks, what is neither running nor waiting
for a core nor the period itself the thread slept on a lock — the interpreter
lock, held by another thread of this program (``stall_lock_*``); the time it
waited for a core is the machine's other load (``stall_cpu_wait_*``). For the
largest lock waits the tick notes where the other thread that ran most in the
interval is now (``sys._current_frames``) — just after the call that held the
lock when that thread held it, since a thread gives it up at the first bytecode
after a long C call returns. That is a lead, not proof: a thread in a call that
lets the lock go (h5py's reads, ``nogil`` kernels) runs too while the UI waits
for a third one. ``stall_sites`` sums the lock waits per such place.
"""

from __future__ import annotations

import gc
import sys
import threading
import time
from collections import defaultdict

import numpy as np
from PySide6.QtCore import QCoreApplication, QElapsedTimer, QTimer

__all__ = ["measure_stalls", "measure_seeks"]

TICK_MS = 5


def _load() -> float:
    """The machine's 1-minute load average (stalls grow when other programs take the cores)."""
    try:
        import os

        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return float("nan")


#: delays longer than this (ms) note where the thread that ran during them is
SITE_DELAY_MS = 15.0


def _schedstat() -> tuple[float, float] | None:
    """(ms run, ms waited for a core) of the calling thread so far, or None where the kernel does not say."""
    try:
        with open("/proc/thread-self/schedstat") as f:
            run_ns, wait_ns = f.read().split()[:2]
        return int(run_ns) / 1e6, int(wait_ns) / 1e6
    except (OSError, ValueError):
        return None


def _thread_clocks() -> dict[int, float]:
    """CPU time (ms) of every thread of the process but the calling one, by thread id."""
    me = threading.get_ident()
    out = {}
    for ident in sys._current_frames():  # every thread running Python, QThreads included
        if ident == me:
            continue
        try:
            out[ident] = time.clock_gettime(time.pthread_getcpuclockid(ident)) * 1e3
        except (AttributeError, OSError, ProcessLookupError):  # not Linux, or the thread just ended
            continue
    return out


def _thread_name(ident: int) -> str:
    """A thread's name: the window's QThreads are named by the class whose ``run`` is on their stack."""
    frame = sys._current_frames().get(ident)
    while frame is not None:
        if frame.f_code.co_name == "run" and "self" in frame.f_locals:
            return type(frame.f_locals["self"]).__name__
        frame = frame.f_back
    return next((t.name for t in threading.enumerate() if t.ident == ident), "?")


def _site(frame, depth: int = 3) -> str:
    """``file:line function`` of the innermost frames of a stack, evsort's own named from the package."""
    parts = []
    while frame is not None and len(parts) < depth:
        name = frame.f_code.co_filename.replace("\\", "/")
        short = name.split("/evsort/")[-1] if "/evsort/" in name else name.rsplit("/", 1)[-1]
        parts.append(f"{short}:{frame.f_lineno} {frame.f_code.co_name}")
        frame = frame.f_back
    return " < ".join(parts)


def measure_stalls(window, path, *, seconds: float = 3.0, speed: float = 1.0) -> dict:
    """Open ``path`` in ``window``, play ``seconds`` of wall time at ``speed``; return stall figures and counts."""
    if not window.open_file(path):
        raise RuntimeError(getattr(window, "last_error", "cannot open"))
    window.speed.setValue(speed)
    first = window.wait_frame(timeout_ms=60_000)
    if first is None:
        raise RuntimeError("no frame from the player")
    delays: list[float] = []
    lock_waits: list[float] = []
    cpu_waits: list[float] = []
    runs: list[float] = []  # of a late tick's interval, the time the UI thread itself ran
    gc_pauses: list[float] = []  # Python's collector in the UI thread
    gc_started = [0.0]
    ui_thread = threading.get_ident()

    def on_gc(phase, info):
        if threading.get_ident() != ui_thread:
            return
        if phase == "start":
            gc_started[0] = time.perf_counter()
        elif gc_started[0]:
            gc_pauses.append((time.perf_counter() - gc_started[0]) * 1e3)
            gc_started[0] = 0.0
    sites: dict[str, list[float]] = defaultdict(lambda: [0, 0.0, 0.0])
    clock = QElapsedTimer()
    last = [None]
    sched_before = [_schedstat()]
    cpu_before = [_thread_clocks()]
    frames = [0]

    def tick():
        now = clock.nsecsElapsed() / 1e6
        sched = _schedstat()
        cpu = _thread_clocks()
        if last[0] is not None:
            interval = now - last[0]
            delay = max(0.0, interval - TICK_MS)
            delays.append(delay)
            if sched is not None and sched_before[0] is not None:
                ran, waited = (a - b for a, b in zip(sched, sched_before[0]))
                cpu_waits.append(min(delay, waited))
                runs.append(min(delay, ran))
                lock_waits.append(min(delay, max(0.0, interval - ran - waited - TICK_MS)))
                others = {k: v - cpu_before[0].get(k, v) for k, v in cpu.items()}
                holder = max(others, key=others.get, default=None)
                if lock_waits[-1] > SITE_DELAY_MS and holder is not None:
                    entry = sites[f"[{_thread_name(holder)}] {_site(sys._current_frames().get(holder))}"]
                    entry[0] += 1
                    entry[1] += lock_waits[-1]
                    entry[2] = max(entry[2], lock_waits[-1])
        last[0] = now
        sched_before[0] = sched
        cpu_before[0] = cpu

    def count_frame(_vf):
        frames[0] += 1

    window.player.frame_ready.connect(count_frame)
    window.frame_handling_ms.clear()
    timer = QTimer()
    timer.setInterval(TICK_MS)
    timer.timeout.connect(tick)
    t_start = first.t_us
    gc.callbacks.append(on_gc)
    clock.start()
    timer.start()
    window.play()
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        QCoreApplication.processEvents()
        time.sleep(0.0005)
    wall = time.perf_counter() - t0
    timer.stop()
    gc.callbacks.remove(on_gc)
    window.pause()
    vf = window.last_frame
    played_us = (vf.t_us - t_start) if vf is not None and vf.t_us is not None else 0
    events = 0
    snap = vf.meters if vf is not None else None
    if snap is not None and snap.rows:
        events = snap.rows[0][2]
    d = np.asarray(delays) if delays else np.zeros(1)
    lk = np.asarray(lock_waits) if lock_waits else np.zeros(1)
    cw = np.asarray(cpu_waits) if cpu_waits else np.zeros(1)
    f = np.asarray(window.frame_handling_ms) if window.frame_handling_ms else np.zeros(1)
    top = sorted(sites.items(), key=lambda kv: kv[1][1], reverse=True)[:8]
    return {
        "stall_max_ms": float(d.max()),
        "stall_p95_ms": float(np.percentile(d, 95)),
        "stall_lock_max_ms": float(lk.max()),
        "stall_lock_p95_ms": float(np.percentile(lk, 95)),
        "stall_cpu_wait_max_ms": float(cw.max()),
        "stall_cpu_wait_p95_ms": float(np.percentile(cw, 95)),
        "stall_ui_run_max_ms": float(max(runs, default=0.0)),
        "ui_gc_max_ms": float(max(gc_pauses, default=0.0)),
        "ui_gc_count": len(gc_pauses),
        "stall_sites": [f"{v[2]:.1f} ms max, {v[1]:.0f} ms in {int(v[0])}: {k}" for k, v in top],
        "ticks": len(delays),
        "ui_frame_max_ms": float(f.max()),
        "ui_frame_p95_ms": float(np.percentile(f, 95)),
        "cpu_load_1min": _load(),
        "frames_drawn": frames[0],
        "stream_s_played": played_us / 1e6,
        "wall_s": wall,
        "events_processed": int(events),
        "realtime_factor": played_us / 1e6 / wall if wall > 0 else 0.0,
    }


def measure_seeks(window, path, *, seeks: int = 12, seed: int = 0) -> dict:
    """Open ``path``, seek to ``seeks`` times spread over the recording (the last at its end) and time each.

    A seek's time runs from the request in the UI thread to the arrival of the
    frame that shows the target time; ``seek_cpu_*`` is the CPU time of the whole
    program (every thread) over the same span, which other programs on the machine
    do not inflate as they do the wall time.
    """
    if not window.open_file(path):
        raise RuntimeError(getattr(window, "last_error", "cannot open"))
    if window.wait_frame(timeout_ms=60_000) is None:
        raise RuntimeError("no frame from the player")
    pb = window.playback
    t_first = pb.t_first
    info_end = None
    if pb.seek_index.complete and len(pb.seek_index):
        info_end = int(pb.seek_index.points()[0][-1])
    if info_end is None:  # no table: the timeline scan gathers the points (and finds the end)
        scan = window.wait_scan(timeout_ms=600_000)
        info_end = int(scan["t_last"])
    rng = np.random.default_rng(seed)
    targets = sorted(rng.integers(t_first, info_end, seeks - 1).tolist()) + [info_end]
    rng.shuffle(targets)  # forward and backward jumps
    times, cpu, trace = [], [], []
    collections = [0]

    def on_gc(phase, info):  # Python's collector, in any thread: a long seek may be a full collection
        if phase == "start" and info.get("generation") == 2:
            collections[0] += 1

    gc.callbacks.append(on_gc)
    try:
        for target in targets:
            chunks_before, full_gcs = pb.chunks_read, collections[0]
            scan_done = window.scan is not None
            t0, c0 = time.perf_counter(), time.process_time()
            window.seek(int(target))
            vf = window.wait_frame(lambda vf, t=int(target): vf.t_us is not None and (vf.t_us >= t - 1 or vf.ended),
                                  timeout_ms=60_000)
            times.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.process_time() - c0) * 1e3)
            if vf is None:
                raise RuntimeError(f"seek to {target} us showed nothing")
            point = pb.resumed_from
            trace.append({
                "target_s": round((target - t_first) / 1e6, 3),
                # the seek point the player resumed at (None: it read from the start)
                "point_s": None if point is None else round((int(point[0]) - t_first) / 1e6, 3),
                "chunks_read": pb.chunks_read - chunks_before,
                "ms": round(times[-1], 1),
                "cpu_ms": round(cpu[-1], 1),
                "scan_done": scan_done,
                "full_gcs": collections[0] - full_gcs,
            })
    finally:
        gc.callbacks.remove(on_gc)
    a = np.asarray(times)
    return {
        "seek_max_ms": float(a.max()),
        "seek_median_ms": float(np.median(a)),
        "seek_cpu_max_ms": float(max(cpu)),
        "seek_cpu_median_ms": float(np.median(cpu)),
        "seeks": len(times),
        "recording_s": (info_end - t_first) / 1e6,
        "seek_points": len(pb.seek_index),
        "seek_points_from": pb.seek_index.source,
        #: per seek, in the order made: target and resume point (s after the first event), reader chunks
        #: decoded, wall and CPU ms, whether the timeline scan had finished, full collections inside
        "seek_log": trace,
    }
