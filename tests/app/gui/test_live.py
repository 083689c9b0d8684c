"""Live: a recording sent through dv-processing's NetworkWriter on loopback, shown and sorted by the window."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

pytest.importorskip("dv_processing")

from evsort.datasets import demo  # noqa: E402
from evsort.inspection.io import open_recording  # noqa: E402
from evsort.inspection.pipeline import Pipeline  # noqa: E402
from evsort.inspection.results import compare_key, decision_row  # noqa: E402
from evsort.inspection.runner import Runner  # noqa: E402

_SERVER = """
import os, sys
from evsort.inspection.io.network import serve_recording
serve_recording(sys.argv[1], int(sys.argv[2]), hold_s=float(sys.argv[3]), wait_client_s=120)
os._exit(0)
"""


@pytest.fixture
def sorting_pipeline(tmp_path):
    """The conveyor preset with the stand-in classifier (labels from the ground truth) and the sorter on."""
    pipe = Pipeline.load("conveyor")
    pipe.insert(pipe.index("eject"), "truth_label", {"truth": str(demo.truth_path("conveyor"))})
    pipe.enable("eject")
    path = tmp_path / "live.toml"
    pipe.save(path)
    return pipe, str(path)


@pytest.fixture
def server(free_port):
    procs = []

    def start(hold_s: float = 0.0) -> str:
        port = free_port()
        procs.append(subprocess.Popen([sys.executable, "-c", _SERVER, str(demo.path("conveyor")), str(port),
                                       str(hold_s)]))
        return f"tcp://127.0.0.1:{port}"

    yield start
    for p in procs:
        p.kill()
        p.wait()


def _keys(decisions) -> list:
    return sorted(compare_key(decision_row(d, "live")) for d in decisions)


def test_a_live_stream_shows_objects_and_decisions_and_ends_cleanly(qtbot, window, sorting_pipeline, server):
    pipe, path = sorting_pipeline
    with open_recording(demo.path("conveyor")) as reader:
        expected = _keys(d for res in Runner(pipe.clone()).run(reader) for d in res.decisions)
    assert len(expected) == 6
    window.use_preset(path)
    url = server()
    assert window.open_source(url, stall_s=60, connect_s=60)
    assert window.playing and window.playback.live
    qtbot.waitUntil(lambda: window.last_frame is not None and window.last_frame.live is not None
                    and window.last_frame.live["ended_by"] is not None, timeout=300_000)
    live = window.last_frame.live
    assert live["ended_by"] == "closed", live
    assert "ended (the server closed it)" in window.statusBar().currentMessage()
    with open_recording(demo.path("conveyor")) as reader:
        total = sum(len(c.events) for c in reader.chunks())
    # every event sent normally comes in; once, on a machine at load 13, dv-processing's NetworkReader stopped
    # after 740 000 of 753 187 events while the server was still sending (it reports that as closed): a lost tail
    # may cost the last object, never change a decision made
    assert 0.95 * total <= live["received"] <= total
    objects = window.objects_panel.store.objects
    got = _keys(o.decision for o in objects if o.decision is not None)
    if live["received"] == total:
        assert got == expected  # the file run's decisions, from the live stream
    else:
        assert len(got) >= len(expected) - 1 and all(k in expected for k in got)
    assert window.objects_panel.table.model().rowCount() == len(objects) >= len(got)
    assert window.last_error is None
    window.seek(0)  # no seeking in a live stream: ignored, the window stays usable
    window.step()
    qtbot.wait(200)
    assert window.player.isRunning() and window.last_error is None


def test_closing_the_window_ends_a_live_stream_that_still_runs(qtbot, window, sorting_pipeline, server):
    _, path = sorting_pipeline
    window.use_preset(path)
    url = server(hold_s=300.0)  # sends the recording, then keeps the connection open without data
    assert window.open_source(url, stall_s=600, connect_s=60)
    qtbot.waitUntil(lambda: window.last_frame is not None and window.last_frame.live["received"] > 0,
                    timeout=300_000)
    player = window.player
    t0 = time.monotonic()
    window.close()
    assert not player.isRunning()
    assert time.monotonic() - t0 < 10  # not the 600 s the stream would wait for events


def test_a_source_nobody_serves_is_reported(qtbot, window, free_port):
    assert not window.open_source(f"tcp://127.0.0.1:{free_port()}", connect_s=0.2)
    assert "cannot connect" in window.last_error
