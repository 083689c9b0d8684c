"""Live input over DV's network protocol on loopback: the same decisions as the file-based run."""

import subprocess
import sys

import pytest

pytest.importorskip("dv_processing")

from evsort.datasets import demo
from evsort.inspection.errors import ConfigError
from evsort.inspection.io import open_recording
from evsort.inspection.io.network import NetworkSource, parse_tcp_url
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.results import compare_key, decision_row
from evsort.inspection.runner import Runner

_SERVER = """
import os, sys, time
from evsort.inspection.io.network import serve_recording
serve_recording(sys.argv[1], int(sys.argv[2]), hold_s=float(sys.argv[3]))  # hold: a stalled source
os._exit(0)
"""


def _pipeline():
    pipe = Pipeline.load("conveyor")
    pipe.insert(pipe.index("eject"), "truth_label", {"truth": str(demo.truth_path("conveyor"))})
    pipe.enable("eject")
    return pipe


def _rows(source):
    rows = []
    for res in Runner(_pipeline()).run(source):
        rows += [compare_key(decision_row(d, "live")) for d in res.decisions]
    return rows


# stall_s leaves room for a slow, shared machine: the server packs events into dv-processing's store one by one
@pytest.mark.parametrize("hold_s, stall_s, ended_by", [(0.0, 60.0, "closed"), (120.0, 8.0, "stalled")])
def test_live_stream_gives_the_file_decisions_and_ends_cleanly(hold_s, stall_s, ended_by, free_port):
    with open_recording(demo.path("conveyor")) as reader:
        expected = _rows(reader)
    port = free_port()
    server = subprocess.Popen([sys.executable, "-c", _SERVER, str(demo.path("conveyor")), str(port), str(hold_s)])
    try:
        src = NetworkSource(f"tcp://127.0.0.1:{port}", stall_s=stall_s, connect_s=60)
        assert (src.info.width, src.info.height) == (346, 260)
        got = _rows(src)
        assert src.ended_by == ended_by
    finally:
        server.kill()
        server.wait()
    assert len(expected) == 6
    assert got == expected


def test_bad_urls_and_no_server(free_port):
    assert parse_tcp_url("tcp://:7777") == ("127.0.0.1", 7777)
    with pytest.raises(ConfigError, match="expected tcp://HOST:PORT"):
        parse_tcp_url("udp://1.2.3.4:5")
    with pytest.raises(ConfigError, match="cannot connect"):
        NetworkSource(f"tcp://127.0.0.1:{free_port()}", connect_s=0.2)


class _LateReader:
    """A stand-in for dv-processing's NetworkReader that reports the connection closed while two batches it
    read are still on their way (its own thread hands them on a few polls later), as seen under load."""

    def __init__(self):
        import numpy as np

        dt = np.dtype([("timestamp", "<i8"), ("x", "<i2"), ("y", "<i2"), ("polarity", "u1")])
        self.batches = []
        for k in range(5):
            a = np.zeros(100, dt)
            a["timestamp"] = np.arange(100) + 100 * k
            self.batches.append(type("Store", (), {"numpy": lambda self, a=a: a, "__len__": lambda self: 100})())
        self.polls = 0

    def getNextEventBatch(self):
        self.polls += 1
        if len(self.batches) > 2 or (self.batches and self.polls > 10):
            return self.batches.pop(0)
        return None

    def isRunning(self):
        return len(self.batches) > 2


@pytest.mark.parametrize("drain_s, received", [(0.0, 300), (0.25, 500)])
def test_batches_after_the_reported_close_are_kept(monkeypatch, drain_s, received):
    from evsort.inspection.io import network
    from evsort.inspection.io.base import StreamInfo

    monkeypatch.setattr(network, "DRAIN_S", drain_s)
    src = NetworkSource.__new__(NetworkSource)  # no connection: the stand-in reader instead
    src.url, src.stall_s, src.min_chunk_events, src.max_wait_s = "tcp://test:1", 5.0, 1, 0.0
    src.ended_by, src._stop, src.batches_after_close = None, False, 0
    src._reader = _LateReader()
    src.info = StreamInfo("tcp://test:1", "dv-network", 64, 48)
    got = sum(len(c.events) for c in src.chunks())
    assert got == received and src.ended_by == "closed"
    assert src.batches_after_close == (2 if drain_s else 0)
