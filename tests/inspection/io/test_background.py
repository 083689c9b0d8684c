"""BackgroundWriter: the wrapped writer gets every chunk in order, failures reach the caller, the file closes."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.events import Events, RecordingChunk
from evsort.inspection.io import open_recording, open_writer
from evsort.inspection.io.background import BackgroundWriter


class _Recorder:
    """A stand-in writer that notes what it got and in which thread; fails on request."""

    format = "fake"
    streams = ("events",)

    def __init__(self, fail_at: int | None = None, gate: threading.Event | None = None):
        self.got: list[int] = []
        self.threads: set[str] = set()
        self.closed = 0
        self.fail_at = fail_at
        self.gate = gate

    def write(self, chunk):
        if self.gate is not None:
            self.gate.wait(10)
        self.threads.add(threading.current_thread().name)
        if self.fail_at is not None and len(self.got) == self.fail_at:
            raise FormatError("out.fake", "disk full")
        self.got.append(int(chunk.events.t[0]))

    def close(self):
        self.closed += 1


def _chunk(t0: int, n: int = 4) -> RecordingChunk:
    t = np.arange(t0, t0 + n, dtype=np.int64)
    return RecordingChunk(Events(t, np.zeros(n, np.uint16), np.zeros(n, np.uint16), np.ones(n, np.int8), 8, 8))


def test_chunks_arrive_in_order_in_the_worker_and_close_closes_once():
    inner = _Recorder()
    with BackgroundWriter(inner, depth=1) as w:
        for i in range(20):
            w.write(_chunk(10 * i))
        assert w.streams == ("events",)  # the wrapped writer's attributes
    w.close()
    assert inner.got == [10 * i for i in range(20)]
    assert inner.threads == {"evsort-writer-fake"}
    assert inner.closed == 1
    with pytest.raises(ValueError, match="closed"):
        w.write(_chunk(0))


def test_a_failure_is_raised_by_a_later_write_or_by_close_and_the_file_still_closes():
    inner = _Recorder(fail_at=2)
    w = BackgroundWriter(inner, depth=1)
    with pytest.raises(FormatError, match="disk full"):
        for i in range(50):  # the failure of chunk 2 surfaces within the next few writes
            w.write(_chunk(10 * i))
    w.close()
    assert inner.got == [0, 10]
    assert inner.closed == 1

    inner = _Recorder(fail_at=0)
    w = BackgroundWriter(inner)
    w.write(_chunk(0))
    with pytest.raises(FormatError, match="disk full"):
        w.close()
    assert inner.closed == 1


def test_write_blocks_when_depth_chunks_wait():
    gate = threading.Event()
    inner = _Recorder(gate=gate)
    w = BackgroundWriter(inner, depth=1)
    w.write(_chunk(0))  # taken by the worker, which waits at the gate
    w.write(_chunk(10))  # waits in the queue
    third = threading.Thread(target=w.write, args=(_chunk(20),))
    third.start()
    third.join(0.2)
    assert third.is_alive()  # blocked: the queue is full
    gate.set()
    third.join(10)
    w.close()
    assert inner.got == [0, 10, 20]


def test_an_aedat4_file_written_in_the_background_reads_back(tmp_path):
    rng = np.random.default_rng(3)
    n = 100_000
    t = np.sort(rng.integers(0, 1_000_000, n)).astype(np.int64)
    ev = Events(t, rng.integers(0, 346, n).astype(np.uint16), rng.integers(0, 260, n).astype(np.uint16),
                np.where(rng.random(n) < 0.5, 1, -1).astype(np.int8), 346, 260)
    with BackgroundWriter(open_writer(tmp_path / "bg.aedat4", 346, 260)) as w:
        for a in range(0, n, 30_000):
            w.write(RecordingChunk(ev[a : a + 30_000]))
    back = [c.events for c in open_recording(tmp_path / "bg.aedat4").chunks()]
    assert np.array_equal(np.concatenate([b.t for b in back]), t)
    assert np.array_equal(np.concatenate([b.x for b in back]), ev.x)
    assert np.array_equal(np.concatenate([b.p for b in back]), ev.p)
