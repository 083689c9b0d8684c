"""The commands that find objects run in memory that does not grow with the number of objects.

A simulated recording of 3 objects and one of 30 (``evsort simulate``, one object
in view at a time, so the tracker's working state is the same) go through each
command in a fresh interpreter (:func:`evsort.app.bench.memory_cli.measure`). The
rise of the resident set's peak above its size before the measured run must stay
within 1.1× that of the short recording plus 2 MiB (the allocator's noise between two
runs is about that); keeping every sample's events, as ``evsort track`` did before,
rose 2.3 → 9.4 MiB here. ``dataset extract`` gets 8 MiB more: it writes two HDF5 files
whose caches and buffers the 3-object recording does not fill (measured 2.0 → 4.7 MiB
for 3 → 30 objects with HDF5's default caches; Python and numpy memory alone, as
tracemalloc sees it, 3.7 → 4.5 MiB). ``view --rerun`` logs to an ``.rrd`` file (see
:mod:`evsort.inspection.rerun_log` for what kept its memory growing with the logged batches).
"""

from __future__ import annotations

import sys

import pytest

from evsort.app.bench.memory_cli import make_recordings, measure

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

OBJECTS = 3


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    return make_recordings(tmp_path_factory.mktemp("mem-objects"), OBJECTS)


def _check(name, recordings, slack_mib=2, repeats=1):
    # the allocator's noise only ever adds to a peak, so the least of `repeats` measurements is the estimate;
    # a command that keeps memory per object rises in every one of them
    small, big = recordings
    runs = [measure(name, small, big) for _ in range(repeats)]
    a = min((r[0] for r in runs), key=lambda m: m["rss_growth"])
    b = min((r[1] for r in runs), key=lambda m: m["rss_growth"])
    assert b["rss_growth"] <= 1.1 * a["rss_growth"] + (slack_mib << 20), (
        f"{name}: peak rose {a['rss_growth'] / 2**20:.1f} MiB for {OBJECTS} objects, "
        f"{b['rss_growth'] / 2**20:.1f} MiB for {10 * OBJECTS}"
    )


def test_track_memory_does_not_grow_with_objects(recordings):
    _check("track", recordings)


@pytest.mark.slow
def test_dataset_extract_memory_does_not_grow_with_objects(recordings):
    _check("dataset extract", recordings, slack_mib=2 + 8)


@pytest.mark.slow
def test_gui_objects_memory_does_not_grow_with_objects(recordings):
    pytest.importorskip("PySide6")
    _check("gui objects", recordings)


@pytest.mark.slow
def test_gui_objects_keep_a_few_kb_each_on_ten_times_the_objects(recordings):
    pytest.importorskip("PySide6")
    from evsort.app.bench.memory_cli import gui_bytes_per_object

    small, big = (gui_bytes_per_object(r) for r in recordings)
    # record (track of 25 rows here), packed thumbnail (~0.9 kB) and the Python objects: 2.9 kB (8.7 kB before)
    assert big <= 4_000 and big <= 1.1 * small, f"{small:.0f} -> {big:.0f} bytes per object"


@pytest.mark.slow
@pytest.mark.parametrize("command", ["classify", "run"])
def test_sorting_commands_memory_does_not_grow_with_objects(recordings, command):
    # the whole pipeline with the bundled balls model (HATS + SVM) and the sorter; rows are one small dict each
    _check(command, recordings)


@pytest.mark.slow
def test_view_rerun_memory_does_not_grow_with_objects(recordings):
    # events, rates, ROI boxes, tracks and thumbnails logged to an .rrd file; the SDK's own allocator kept the
    # freed batches resident before `import_rerun` (3 → 30 objects rose ~7 → 11-13 MiB, now ~7 → ~8 on a quiet
    # machine); under CI's load one run rose 6.5 → 10.2 MiB (the SDK's writer thread behind), hence two runs
    pytest.importorskip("rerun")
    _check("view --rerun", recordings, repeats=2)


def test_bench_memory_row(capsys, monkeypatch, tmp_path):
    import json

    from evsort.app.bench import memory_cli
    from evsort.app.cli.main import main

    calls = []
    monkeypatch.setattr(memory_cli, "make_recordings", lambda folder, objects: (tmp_path / "a.h5", tmp_path / "b.h5"))

    def fake_measure(name, small, big, config):
        calls.append((name, small.name, big.name, config))
        return {"base": 200 << 20, "peak": 202 << 20, "rss_growth": 2 << 20}, {
            "base": 200 << 20, "peak": 203 << 20, "rss_growth": 3 << 20}

    monkeypatch.setattr(memory_cli, "measure", fake_measure)
    assert main(["bench", "memory", "--command", "track", "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert calls == [("track", "a.h5", "b.h5", "freefall")]
    assert row["task"] == "memory track" and row["objects"] == "3→30"
    assert (row["peak_1x_MiB"], row["peak_10x_MiB"], row["growth_1x_MiB"], row["growth_10x_MiB"]) == (202, 203, 2, 3)
    assert main(["bench", "memory", "--command", "nope"]) == 2
