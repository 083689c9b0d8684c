"""``evsort bench e2e``: what a measured process reports, and rows of both whole processes on a small file."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from evsort.app.bench import e2e
from evsort.inspection.events import Events
from evsort.inspection.io import open_writer


def test_a_measured_process_reports_its_own_peak_memory_and_cpu():
    # 64 MiB touched by the child: its peak is that plus an interpreter, not this (larger) test process
    r = e2e._measure([sys.executable, "-c", "b = bytearray(64 << 20); print(len(b))"], e2e._child_env())
    assert r["stdout"].strip() == str(64 << 20)
    assert 64 < r["peak_mib"] < 64 + 60
    assert r["cpu"] > 0 and r["wall"] >= r["cpu"] * 0.5


def test_a_failing_process_is_an_error_with_its_message():
    with pytest.raises(RuntimeError, match="exit 3.*boom"):
        code = "import sys; print('boom', file=sys.stderr); sys.exit(3)"
        e2e._measure([sys.executable, "-c", code], e2e._child_env())


@pytest.mark.slow
def test_rows_of_both_processes_on_a_small_file(tmp_path):
    pytest.importorskip("dv_processing")
    # times start after the window: dv-processing's map starts at t = 0 (docs/filters.md), evsort's at "never"
    src = _random_recording(tmp_path / "in.aedat4", 200_000, (64, 48), (10_000, 400_000), seed=5)
    n = 200_000
    rows = e2e.e2e_rows(src, repeat=1)
    assert [r.implementation for r in rows] == [
        "evsort", "dv-processing", "evsort (imports only)", "dv-processing (import only)"
    ]
    assert rows[2].extra["events_out"] is None and rows[3].extra["events_out"] is None  # the floors read nothing
    for r in rows:
        d = r.as_dict()
        assert d["task"] == e2e.TASK and d["events"] == n and d["runs"] == 1
        assert d["seconds"] > 0 and d["mev_per_s"] > 0 and d["peak_mib"] > 0
    # evsort with dt - 1 makes dv-processing's decisions: the same events kept
    assert rows[0].extra["events_out"] == rows[1].extra["events_out"] > 0
    assert rows[1].extra["x_dv"] == 1.0


def _random_recording(path, n: int, size: tuple[int, int], t_range: tuple[int, int], seed: int):
    """``n`` uniformly random events over ``size`` and ``t_range`` (the first at its start), written as AEDAT4."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(t_range[0], t_range[1], n)).astype(np.int64)
    t[0] = t_range[0]
    w, h = size
    ev = Events(t, rng.integers(0, w, n).astype(np.uint16), rng.integers(0, h, n).astype(np.uint16),
                np.where(rng.random(n) < 0.5, 1, -1).astype(np.int8), w, h)
    with open_writer(path, w, h) as out:
        out.write(ev)
    return path


@pytest.mark.slow
def test_kept_counts_agree_after_dv_processings_start_up_window(tmp_path):
    """A stream starting at t = 0: dv-processing keeps more in the first dt (its map starts at 0), the same after."""
    pytest.importorskip("dv_processing")
    src = _random_recording(tmp_path / "in.aedat4", 60_000, (32, 24), (0, 100_000), seed=7)
    rows = e2e.e2e_rows(src, repeat=1)
    ours, dv = rows[0].extra, rows[1].extra
    assert dv["events_out"] > ours["events_out"]  # the first 500 µs
    assert ours["events_out_after_dt"] == dv["events_out_after_dt"] > 0
    assert ours["events_out"] - ours["events_out_after_dt"] < dv["events_out"] - dv["events_out_after_dt"]
