"""A tiny test-only format, so the commands' logic is tested apart from the real readers.

``evtest``: the magic ``EVTEST1\\n``, width and height as little-endian uint16,
then packed 13-byte records (t int64, x uint16, y uint16, p int8) and nothing
else. The reader yields ``CHUNK`` events per chunk and points errors at the
record's byte offset; the writer stores events and triggers (triggers as a
second file ``<path>.trig`` — enough to check that convert carries a side stream).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evsort.inspection.events import Events, RecordingChunk, Triggers
from evsort.inspection.io import base as io_base

MAGIC = b"EVTEST1\n"
HEADER = len(MAGIC) + 4
RECORD = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "i1")])
CHUNK = 1000
TRIGGER_EVERY = 2500


class EvtestReader(io_base.Reader):
    format = "evtest"
    extensions = (".evtest",)
    description = "test-only packed records"

    def __init__(self, path, *, repair=False):
        super().__init__(path, repair=repair)
        with open(self.path, "rb") as f:
            head = f.read(HEADER)
        if head[: len(MAGIC)] != MAGIC:
            raise self.error("not an evtest file (bad magic)", offset=0)
        if len(head) < HEADER:
            raise self.error("header is truncated", offset=len(head))
        w, h = np.frombuffer(head[len(MAGIC) :], "<u2")
        size = self.path.stat().st_size
        streams = ["events", "triggers"] if Path(str(self.path) + ".trig").exists() else ["events"]
        self.info = io_base.StreamInfo(
            str(self.path), "evtest", int(w), int(h), streams, {"maker": "tests"}, (size - HEADER) // RECORD.itemsize
        )

    @classmethod
    def sniff(cls, head, path):
        return head.startswith(MAGIC)

    def _chunks(self):
        trig_path = Path(str(self.path) + ".trig")
        trig = np.fromfile(trig_path, "<i8") if trig_path.exists() else np.empty(0, np.int64)
        ti = 0
        with open(self.path, "rb") as f:
            f.seek(HEADER)
            off = HEADER
            while True:
                buf = f.read(CHUNK * RECORD.itemsize)
                if not buf:
                    break
                if len(buf) % RECORD.itemsize:
                    whole = len(buf) - len(buf) % RECORD.itemsize
                    raise self.error("file ends inside an event record (truncated)", offset=off + whole)
                rec = np.frombuffer(buf, RECORD)
                ev = Events(rec["t"], rec["x"], rec["y"], rec["p"], self.width, self.height)
                tj = ti + int(np.searchsorted(trig[ti:], rec["t"][-1], "right"))
                tr = Triggers(trig[ti:tj], np.ones(tj - ti, np.int16)) if tj > ti else None
                ti = tj
                yield RecordingChunk(ev, triggers=tr, extra={"byte_offset": off, "bytes_per_event": RECORD.itemsize})
                off += len(buf)


class EvtestWriter(io_base.Writer):
    format = "evtest"
    extensions = (".evtest",)
    description = "test-only packed records"
    streams = ("events", "triggers")

    def __init__(self, path, width, height, *, metadata=None):
        super().__init__(path, width, height, metadata=metadata)
        self._f = open(self.path, "wb")
        self._f.write(MAGIC + np.array([width, height], "<u2").tobytes())
        self._trig = []

    def write(self, chunk):
        if isinstance(chunk, Events):
            chunk = RecordingChunk(chunk)
        ev = chunk.events
        rec = np.empty(len(ev), RECORD)
        rec["t"], rec["x"], rec["y"], rec["p"] = ev.t, ev.x, ev.y, ev.p
        self._f.write(rec.tobytes())
        if chunk.triggers is not None and len(chunk.triggers):
            self._trig.append(chunk.triggers.t.copy())

    def close(self):
        if self._f is not None:
            self._f.close()
            self._f = None
            if self._trig:
                np.concatenate(self._trig).astype("<i8").tofile(str(self.path) + ".trig")


@pytest.fixture
def evtest():
    """Register the evtest reader and writer for one test."""
    from evsort.inspection import io  # noqa: F401  (built-ins first, so ours is an addition)

    io_base.register_reader(EvtestReader)
    io_base.register_writer(EvtestWriter)
    try:
        yield sys.modules[__name__]
    finally:
        io_base.READERS.pop("evtest", None)
        io_base.WRITERS.pop("evtest", None)


def make_events(n=5000, w=64, h=48, seed=1) -> Events:
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.integers(0, 20, n)).astype(np.int64) + 1_000
    return Events(t, rng.integers(0, w, n), rng.integers(0, h, n), np.where(rng.random(n) < 0.3, 1, -1), w, h)


def write_evtest(path: Path, ev: Events, triggers: np.ndarray | None = None, *, raw: bool = False) -> Path:
    """Write ``ev`` as evtest (``raw`` skips nothing: bad events are stored as given)."""
    with EvtestWriter(path, ev.width, ev.height) as w:
        w.write(ev)
        if triggers is not None:
            w._trig.append(np.asarray(triggers, np.int64))
    return path


@pytest.fixture
def make_evtest(tmp_path, evtest):
    def make(name="rec.evtest", ev=None, triggers=None):
        return write_evtest(tmp_path / name, make_events() if ev is None else ev, triggers)

    return make


def run_cli(*args, cwd=None) -> subprocess.CompletedProcess:
    """Run ``python -m evsort.app ARGS`` in a fresh process (only built-in formats)."""
    env = dict(os.environ, EVSORT_NO_PROGRESS="1")
    env.pop("EVSORT_DEBUG", None)
    return subprocess.run(
        [sys.executable, "-m", "evsort.app", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=cwd,
    )


@pytest.fixture
def cli():
    return run_cli
