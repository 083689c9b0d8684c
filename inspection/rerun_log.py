"""Logging a pipeline run to rerun: events, frames, ROI boxes, tracks, object thumbnails, event rates.

Everything goes on one timeline, ``stream_time`` (seconds after the first
event). Events are logged as ``Points2D`` coloured by polarity, one batch per
``batch_us`` of stream time; above ``max_points_per_s`` they are thinned by a
fixed stride, so the viewer keeps up with fast sensors (the rates logged are
always the true ones). Objects arrive when the tracker hands them on — after
they left the view — and are logged back at the times of their track rows.

Memory stays flat over hours of recording, for two reasons. Objects are logged
into a fixed set of entity slots (``camera/objects/<k>``, ``camera/tracks/<k>``,
``objects/<k>``; the label names the object): rerun's SDK keeps a few kB per
entity path it has seen, so one path per object grew by ~2.5 kB an object.
And the logger waits for rerun's writer (a blocking flush) after every
``flush_bytes`` of logged data: the SDK queues without bound when logging
outpaces its file or network sink, and on a busy machine that queue was the
growth (30 000 batches of 5000 points at load 10: 105 -> 630 MB; 105 -> 124 MB
with a flush every 100 batches). And rerun-sdk's Rust core allocates through
its own copy of mimalloc, which keeps freed pages resident for a purge delay
(1 s in rerun-sdk 0.47's build; ``MIMALLOC_VERBOSE=1`` prints it) and purges
only when that thread allocates again: the SDK's batcher and writer threads free
each logged batch and then wait, so their freed pages piled up with the batches
logged (``evsort view`` on 3 and 30 simulated objects rose
~7 and 11-13 MiB; tracemalloc saw 0.1 MiB of Python memory left and a 4 MiB
Python peak either way, ``MALLOC_ARENA_MAX=1``, arrow's system allocator and
flushing more often changed nothing). :func:`import_rerun` loads the SDK with
``MIMALLOC_PURGE_DELAY=0`` (pages go back at once): 3 → 30 objects rise ~7 and
~8 MiB, the same as the pipeline alone without logging, at no measurable CPU cost.

A recording stream is made with ``send_properties=False`` (no environment
facts sent along) and never spawns or serves anything unless asked. Used by
``evsort view FILE --rerun`` and the GUI's rerun actions.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .objects import ObjectSample
from .render import OFF_COLOUR, ON_COLOUR, object_image_rgb

__all__ = [
    "RerunLogger",
    "import_rerun",
    "decimate",
    "rerun_binary",
    "can_spawn_viewer",
    "serve_web_viewer",
    "stop_server",
    "free_port",
    "log_run",
]

TIMELINE = "stream_time"


def import_rerun():
    """Import rerun-sdk with its allocator set to hand freed pages back at once; return the module.

    The SDK's mimalloc reads ``MIMALLOC_PURGE_DELAY`` when its library loads, so
    the variable is set for the import only (a value already in the environment
    wins) and taken away afterwards: the viewer and other children keep their defaults.

    Raises
    ------
    ConfigError
        rerun-sdk is not installed.
    """
    loaded = sys.modules.get("rerun")
    if loaded is not None:  # its allocator is set up already, whatever the environment says now
        return loaded
    had = "MIMALLOC_PURGE_DELAY" in os.environ
    if not had:
        os.environ["MIMALLOC_PURGE_DELAY"] = "0"
    try:
        import rerun
    except ImportError as exc:  # the desktop bundle and installs without the [viz] extra
        raise ConfigError(f"rerun logging needs rerun-sdk, which is not installed here ({exc}); "
                          "install evsort's [viz] extra") from None
    finally:
        if not had:
            del os.environ["MIMALLOC_PURGE_DELAY"]
    return rerun


def decimate(n: int, budget: int) -> np.ndarray | slice:
    """Indices keeping at most ``budget`` of ``n`` events by a fixed stride (a slice when all fit)."""
    if budget <= 0:
        return slice(0, 0)
    if n <= budget:
        return slice(None)
    stride = -(-n // budget)  # ceil
    return slice(0, n, stride)


def rerun_binary() -> str | None:
    """Path of the ``rerun`` viewer program: the one rerun-sdk ships, else one on PATH.

    The ``rerun`` script in a virtual environment's ``bin`` is a Python wrapper
    that starts the real program as a child; ending the wrapper would leave that
    child running, so the shipped program is called directly.
    """
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun")


def can_spawn_viewer() -> bool:
    """Whether a native viewer window can open here (a viewer program and a display)."""
    if rerun_binary() is None:
        return False
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def serve_web_viewer(
    rrd: str | os.PathLike, *, web_port: int | None = None, grpc_port: int | None = None
) -> tuple[subprocess.Popen, str]:
    """Serve a saved recording to browsers on 127.0.0.1 only; return the server process and the URL.

    Runs ``rerun --serve-web --bind 127.0.0.1``: the SDK's own server listens on
    every interface, which an inspection PC on a factory network should not do.
    Ports default to free ones (several windows may serve at once).
    """
    web_port = web_port or free_port()
    grpc_port = grpc_port or free_port()
    exe = rerun_binary()
    if exe is None:
        raise ConfigError("the rerun viewer program is not installed (pip install rerun-sdk)")
    cmd = [
        exe,
        "--serve-web",
        "--bind",
        "127.0.0.1",
        "--web-viewer-port",
        str(web_port),
        "--port",
        str(grpc_port),
        str(rrd),
    ]
    # its own process group, so stop_server ends it with every child it may start
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    url = f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
    return proc, url


def stop_server(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """End a server from :func:`serve_web_viewer` and its process group."""
    import signal

    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except (ProcessLookupError, PermissionError, AttributeError):
        proc.terminate()
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError, AttributeError):
            proc.kill()
        proc.wait(timeout_s)


class RerunLogger:
    """Logs :class:`~evsort.inspection.runner.PacketResult`\\ s to a rerun recording.

    Parameters
    ----------
    name : str
        Recording name shown in the viewer.
    width, height : int
        Sensor size.
    save : path, optional
        Write the recording to this ``.rrd`` file.
    spawn : bool
        Open a native viewer and stream to it.
    max_points_per_s : int
        Events per second of stream time logged at most (the rest thinned out).
    batch_us : int
        Stream time gathered into one logged batch.
    object_slots : int
        Entity slots objects are logged into (more than ever live at once; a slot is reused once its
        last object has ended).
    flush_bytes : int
        Logged bytes after which the logger waits for rerun's writer to catch up.
    """

    def __init__(self, name: str, width: int, height: int, *, save=None, spawn: bool = False,
                 max_points_per_s: int = 500_000, batch_us: int = 10_000, object_slots: int = 32,
                 flush_bytes: int = 8 << 20):
        rr = import_rerun()
        if not save and not spawn:
            raise ConfigError("rerun logging needs a place to go: save to an .rrd file or spawn a viewer")
        if os.environ.get("RERUN", "").strip().lower() in ("0", "off", "false", "no"):
            # rerun would silently drop everything: say so instead of writing nothing
            raise ConfigError(f"rerun logging is switched off by RERUN={os.environ['RERUN']} in the environment")
        self.rr = rr
        self.width, self.height = int(width), int(height)
        self.max_points_per_s = int(max_points_per_s)
        self.batch_us = int(batch_us)
        self.rec = rr.RecordingStream("evsort", recording_id=name, send_properties=False)
        if save:
            self.rec.save(str(save))
        if spawn:
            self.rec.spawn(connect=not save)
        self.t0: int | None = None
        self._batch: list = []
        self._raw = 0
        self._batch_end: int | None = None
        self.logged_points = 0
        self.logged_objects = 0
        if object_slots < 1 or flush_bytes < 1:
            raise ConfigError("rerun logging: object_slots and flush_bytes must be at least 1")
        self._slot_end = np.full(int(object_slots), np.iinfo(np.int64).min, dtype=np.int64)
        self.flush_bytes = int(flush_bytes)
        self._unflushed = 0
        self.rec.log(
            "camera", rr.Boxes2D(mins=[0, 0], sizes=[self.width, self.height], colors=[(90, 90, 90)]), static=True
        )

    def _time(self, t_us: float) -> None:
        self.rec.set_time(TIMELINE, duration=(t_us - self.t0) / 1e6)

    def log_result(self, res) -> None:
        """Take one packet's result: events (after the filters), frames, rates, finished objects."""
        if res.raw is not None:
            if self.t0 is None:
                self.t0 = res.raw.t_start
                self._batch_end = self.t0 + self.batch_us
            if res.raw.t_end > self._batch_end:
                self._flush_batch()
                while self._batch_end < res.raw.t_end:
                    self._batch_end += self.batch_us
            self._raw += len(res.raw.events)
            if res.packet is not None:
                self._batch.append(res.packet)
        for s in res.samples:
            self.log_object(s)

    def _flush_batch(self) -> None:
        rr = self.rr
        if self.t0 is None or self._batch_end is None:
            return
        t_end = self._batch_end
        self._time(t_end)
        evs = [p.events for p in self._batch if len(p.events)]
        n = sum(len(e) for e in evs)
        span_s = self.batch_us / 1e6
        if evs:
            x = np.concatenate([e.x for e in evs])
            y = np.concatenate([e.y for e in evs])
            p = np.concatenate([e.p for e in evs])
            keep = decimate(n, int(self.max_points_per_s * span_s))
            x, y, p = x[keep], y[keep], p[keep]
            colours = np.where((p > 0)[:, None], np.array(ON_COLOUR, np.uint8), np.array(OFF_COLOUR, np.uint8))
            pos = np.stack([x.astype(np.float32) + 0.5, y.astype(np.float32) + 0.5], axis=1)
            self.rec.log("camera/events", rr.Points2D(pos, colors=colours, radii=0.5))
            self.logged_points += len(x)
            self._logged(pos.nbytes + colours.nbytes)
        else:
            self.rec.log("camera/events", rr.Clear(recursive=False))
        for pkt in self._batch:
            fr = pkt.frames
            if fr is not None and len(fr):
                self._time(int(fr.t[-1]))
                self.rec.log("camera/frame", rr.Image(fr.images[-1]))
                self._logged(fr.images[-1].nbytes)
        self._time(t_end)
        self.rec.log("rates/raw", rr.Scalars(self._raw / span_s))
        self.rec.log("rates/filtered", rr.Scalars(n / span_s))
        self._batch = []
        self._raw = 0

    def log_object(self, s: ObjectSample) -> None:
        """An object's ROI box along its track, its path, and a thumbnail of its events at its end."""
        rr = self.rr
        if self.t0 is None:
            self.t0 = s.t_start_us
        slot = self._slot_for(int(s.t_start_us), int(s.t_end_us))
        path = f"camera/objects/{slot}"
        tr = s.track
        step = max(1, int(np.ceil(len(tr) / max(1, (s.t_end_us - s.t_start_us) / self.batch_us))))
        half = s.roi_size / 2
        label = f"#{s.object_id}" + (f" {s.label}" if s.label else "")
        for row in tr[::step]:
            t, x, y = row[0], row[1], row[2]
            fv = s.fully_visible_us
            full = fv is not None and fv[0] <= t <= fv[1]
            self._time(t)
            self.rec.log(path, rr.Boxes2D(centers=[x, y], half_sizes=[half, half], labels=label,
                                          colors=[(60, 220, 90) if full else (255, 150, 40)]))
        self._time(s.t_end_us)
        self.rec.log(path, rr.Clear(recursive=False))
        if len(tr) >= 2:
            self.rec.log(f"camera/tracks/{slot}", rr.LineStrips2D([tr[:, 1:3]], colors=[(255, 255, 255)]))
        thumb = object_image_rgb(s)
        self.rec.log(f"objects/{slot}", rr.Image(thumb))
        self.logged_objects += 1
        self._logged(thumb.nbytes + tr.nbytes)

    def _slot_for(self, t_start: int, t_end: int) -> int:
        """The entity slot of an object living from ``t_start`` to ``t_end``: a free one, else the longest-ended."""
        free = np.flatnonzero(self._slot_end < t_start)
        k = int(free[0]) if len(free) else int(np.argmin(self._slot_end))
        self._slot_end[k] = t_end
        return k

    def _logged(self, nbytes: int) -> None:
        self._unflushed += int(nbytes)
        if self._unflushed >= self.flush_bytes:
            self.rec.flush()
            self._unflushed = 0

    def close(self) -> None:
        self._flush_batch()
        self.rec.flush()
        self.rec.disconnect()


def log_run(runner, source, logger: RerunLogger, *, progress=None) -> None:
    """Run ``runner`` over ``source`` and log every result; ``progress(t_us)`` is called per packet."""
    try:
        for res in runner.run(source):
            logger.log_result(res)
            if progress is not None and res.raw is not None:
                progress(res.raw.t_end)
    finally:
        logger.close()
