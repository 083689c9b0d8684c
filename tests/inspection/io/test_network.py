"""Live input over DV's network protocol on loopback: the same decisions as the file-based run."""

import socket
import subprocess
import sys
import time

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


def _free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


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


@pytest.mark.parametrize("hold_s, ended_by", [(0.0, "closed"), (30.0, "stalled")])
def test_live_stream_gives_the_file_decisions_and_ends_cleanly(hold_s, ended_by):
    with open_recording(demo.path("conveyor")) as reader:
        expected = _rows(reader)
    port = _free_port()
    server = subprocess.Popen([sys.executable, "-c", _SERVER, str(demo.path("conveyor")), str(port), str(hold_s)])
    try:
        src = NetworkSource(f"tcp://127.0.0.1:{port}", stall_s=1.0, connect_s=60)
        assert (src.info.width, src.info.height) == (346, 260)
        t0 = time.monotonic()
        got = _rows(src)
        assert src.ended_by == ended_by
        assert time.monotonic() - t0 < 25
    finally:
        server.kill()
        server.wait()
    assert len(expected) == 6
    assert got == expected


def test_bad_urls_and_no_server():
    assert parse_tcp_url("tcp://:7777") == ("127.0.0.1", 7777)
    with pytest.raises(ConfigError, match="expected tcp://HOST:PORT"):
        parse_tcp_url("udp://1.2.3.4:5")
    with pytest.raises(ConfigError, match="cannot connect"):
        NetworkSource(f"tcp://127.0.0.1:{_free_port()}", connect_s=0.2)
