"""The window seeks to the end of a long recording from a seek point near it (formats without a table fill their
points in the background scan), and `evsort bench gui --json` prints the seek row beside the stall row.

The time bound itself (≤ 200 ms in an hour) is a figure of `evsort bench gui`, not asserted here."""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.gui

N_EVENTS = 400_000
RATE = 20_000.0  # 20 s


@pytest.fixture(scope="module", params=["atis-bin", "event-stream"])
def long_recording(request, tmp_path_factory):
    from evsort.app.cli.gui_cli import SEEK_FORMATS, _long_recording

    _, w, h = SEEK_FORMATS[request.param]
    return _long_recording(tmp_path_factory.mktemp("long"), N_EVENTS / RATE / 3600, RATE, request.param), (w, h)


def test_seek_to_the_end_resumes_at_a_point_near_it(window, long_recording):
    path, size = long_recording
    assert window.open_file(path)
    assert window.wait_frame(timeout_ms=120_000) is not None
    scan = window.wait_scan(timeout_ms=300_000)
    pb = window.playback
    assert (pb.width, pb.height) == size
    assert pb.seek_index.source == "reading" and len(pb.seek_index) >= 10  # .bin: every 32768 events
    end = int(scan["t_last"])
    before = pb.chunks_read
    window.seek(end)
    vf = window.wait_frame(lambda vf: vf.t_us is not None and (vf.t_us >= end - 1 or vf.ended), timeout_ms=60_000)
    assert vf is not None and vf.t_us >= end - 1
    from evsort.inspection.playback import WARMUP_US

    pts_t, _ = pb.seek_index.points()
    t_skip = end - pb.accumulator.accumulation_us - WARMUP_US  # the player decodes from here on
    assert pb.resumed_from is not None and pb.resumed_from[0] == pts_t[pts_t < t_skip][-1]  # the latest point
    assert pb.chunks_read - before <= 3


def test_bench_gui_json_has_the_stall_and_the_seek_rows(qapp, capsys):
    from evsort.app.cli.main import main

    rc = main(["bench", "gui", "--rate", "2e5", "--seconds", "0.5", "--sensor", "64x48", "--seek-hours", "0.002",
               "--seek-rate", "20000", "--seek-format", "event-stream", "--thread-nice", "0:0", "--json"])
    assert rc == 0
    rows = json.loads(capsys.readouterr().out)
    stall, seek = rows
    assert stall["stall_max_ms"] >= stall["stall_p95_ms"] >= 0 and stall["thread_nice"] == "0:0"
    # a stall's parts: the UI thread's own running, waits for the lock, waits for a core; its collector pauses
    for part in ("stall_ui_run_max_ms", "stall_lock_max_ms", "stall_cpu_wait_max_ms"):
        assert 0 <= stall[part] <= stall["stall_max_ms"], part
    assert stall["ui_gc_count"] >= 0 and stall["ui_gc_max_ms"] >= 0
    assert "event-stream" in seek["task"] and seek["seek_max_ms"] >= seek["seek_median_ms"] > 0
    assert seek["seeks"] == 12 and seek["seek_points_from"] == "reading" and seek["seek_cpu_max_ms"] > 0
    # every seek logged: where it went, the point it resumed at (at or before it), what it read and took
    log = seek["seek_log"]
    assert len(log) == 12 and max(e["ms"] for e in log) == pytest.approx(seek["seek_max_ms"], abs=0.06)
    assert max(e["target_s"] for e in log) == pytest.approx(seek["recording_s"], abs=1e-3)  # one at the very end
    for e in log:
        assert e["point_s"] is None or 0 <= e["point_s"] <= e["target_s"]
        assert e["chunks_read"] >= 1 and e["cpu_ms"] >= 0 and e["full_gcs"] >= 0
        assert e["scan_done"] is True  # a file without a table: the seeks wait for the scan's points
    assert main(["bench", "gui", "--seek-format", "tiff", "--seconds", "0.1"]) == 2
