"""How responsive the window stays while playing: event-loop stalls measured with a fast timer.

A 5 ms ``QTimer`` runs in the UI thread while the window plays a recording.
Each tick that comes late by more than the period shows how long the event loop
was blocked (drawing, handling a frame); the figures reported are the largest
and the 95th-percentile delay in ms. The UI thread's own time per frame
(``ui_frame_*``) is reported beside them: the rest of a stall is the worker
thread holding the interpreter lock, or other programs holding the cores.
"""

from __future__ import annotations

import time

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


def measure_stalls(window, path, *, seconds: float = 3.0, speed: float = 1.0) -> dict:
    """Open ``path`` in ``window``, play ``seconds`` of wall time at ``speed``; return stall figures and counts."""
    if not window.open_file(path):
        raise RuntimeError(getattr(window, "last_error", "cannot open"))
    window.speed.setValue(speed)
    first = window.wait_frame(timeout_ms=60_000)
    if first is None:
        raise RuntimeError("no frame from the player")
    delays: list[float] = []
    clock = QElapsedTimer()
    last = [None]
    frames = [0]

    def tick():
        now = clock.nsecsElapsed() / 1e6
        if last[0] is not None:
            delays.append(max(0.0, now - last[0] - TICK_MS))
        last[0] = now

    def count_frame(_vf):
        frames[0] += 1

    window.player.frame_ready.connect(count_frame)
    window.frame_handling_ms.clear()
    timer = QTimer()
    timer.setInterval(TICK_MS)
    timer.timeout.connect(tick)
    t_start = first.t_us
    clock.start()
    timer.start()
    window.play()
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        QCoreApplication.processEvents()
        time.sleep(0.0005)
    wall = time.perf_counter() - t0
    timer.stop()
    window.pause()
    vf = window.last_frame
    played_us = (vf.t_us - t_start) if vf is not None and vf.t_us is not None else 0
    events = 0
    snap = vf.meters if vf is not None else None
    if snap is not None and snap.rows:
        events = snap.rows[0][2]
    d = np.asarray(delays) if delays else np.zeros(1)
    f = np.asarray(window.frame_handling_ms) if window.frame_handling_ms else np.zeros(1)
    return {
        "stall_max_ms": float(d.max()),
        "stall_p95_ms": float(np.percentile(d, 95)),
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
    frame that shows the target time.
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
    times = []
    for target in targets:
        t0 = time.perf_counter()
        window.seek(int(target))
        vf = window.wait_frame(lambda vf, t=int(target): vf.t_us is not None and (vf.t_us >= t - 1 or vf.ended),
                              timeout_ms=60_000)
        times.append((time.perf_counter() - t0) * 1e3)
        if vf is None:
            raise RuntimeError(f"seek to {target} us showed nothing")
    a = np.asarray(times)
    return {
        "seek_max_ms": float(a.max()),
        "seek_median_ms": float(np.median(a)),
        "seeks": len(times),
        "recording_s": (info_end - t_first) / 1e6,
        "seek_points": len(pb.seek_index),
        "seek_points_from": pb.seek_index.source,
    }
