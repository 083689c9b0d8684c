"""Labelled noisy streams and the STC ROC harness (`evsort bench denoise-roc`)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from evsort.app.bench import denoise_roc as roc
from evsort.app.cli.main import main
from evsort.inspection.events import Events


@pytest.fixture(scope="module")
def clean():
    return roc.moving_scene(duration_us=100_000, seed=3)


def test_scene_is_sorted_inside_the_sensor_and_deterministic(clean):
    clean.validate()
    assert clean.sensor_size == (346, 260) and len(clean) > 20_000
    assert set(np.unique(clean.p)) == {-1, 1}
    assert roc.moving_scene(duration_us=100_000, seed=3) == clean
    assert roc.moving_scene(duration_us=100_000, seed=4) != clean


def test_injected_noise_matches_the_asked_rate_and_labels(clean):
    s = roc.label_stream(clean, 20.0, hot_pixels=5, hot_rate_hz=(1000, 1000), seed=2)
    s.events.validate()
    assert s.count(roc.SIGNAL) == len(clean)
    expected = 20.0 * 346 * 260 * (clean.t_end + 1 - clean.t_start) / 1e6
    assert s.count(roc.NOISE) == pytest.approx(expected, rel=0.02)
    assert s.count(roc.HOT) == pytest.approx(5 * 1000 * 0.1, rel=0.15)
    hot = s.events.y[s.labels == roc.HOT].astype(int) * 346 + s.events.x[s.labels == roc.HOT]
    assert len(np.unique(hot)) == 5
    # the signal events are the clean stream, in order
    sig = s.labels == roc.SIGNAL
    assert np.array_equal(s.events.t[sig], clean.t) and np.array_equal(s.events.x[sig], clean.x)


def test_evaluate_counts():
    ev = Events([0, 1, 2, 3, 4], [0] * 5, [0] * 5, [1] * 5, 2, 2)
    s = roc.LabelledEvents(ev, np.array([0, 0, 1, 1, 2], np.int8))
    pt = roc.evaluate(s, np.array([True, False, True, False, False]), noise_hz=1, dt_us=10, k=1, radius=1)
    assert (pt.tpr, pt.fpr, pt.signal, pt.noise, pt.kept) == (0.5, 1 / 3, 2, 3, 2)


def test_sweep_trends(clean):
    pts = roc.sweep(clean, noise_rates_hz=(5.0,), dts_us=(200, 1000, 5000), ks=(1, 2))
    by = {(p.k, p.dt_us): p for p in pts}
    for k in (1, 2):
        # a longer window keeps more of both
        assert by[(k, 200)].tpr <= by[(k, 1000)].tpr <= by[(k, 5000)].tpr
        assert by[(k, 200)].fpr <= by[(k, 1000)].fpr <= by[(k, 5000)].fpr
    for dt in (200, 1000, 5000):
        # k = 2 is stricter than k = 1
        assert by[(2, dt)].fpr < by[(1, dt)].fpr and by[(2, dt)].tpr <= by[(1, dt)].tpr
    # the filter separates: correlated signal survives far better than noise
    assert by[(2, 1000)].tpr > 0.8 and by[(2, 1000)].fpr < 0.05


def test_conveyor_recording_size_and_content():
    rec = roc.conveyor_recording(300_000, noise_hz=2.0, hot_pixels=10, seed=1)
    assert len(rec) == 300_000
    rec.events.validate()
    assert rec.count(roc.NOISE) > 1000 and rec.count(roc.HOT) > 100 and rec.count(roc.SIGNAL) > 200_000


def test_cli_writes_csv_and_png(tmp_path, capsys):
    rc = main(["bench", "denoise-roc", "--out-dir", str(tmp_path), "--duration-ms", "60", "--noise-hz", "2,10",
               "--dt-us", "500,2000", "--k", "1,2", "--json"])
    assert rc == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 8 and {"tpr", "fpr", "task", "mev_per_s"} <= set(rows[0])
    with (tmp_path / "denoise_roc.csv").open() as f:
        table = list(csv.DictReader(f))
    assert len(table) == 8 and set(table[0]) >= {"noise_hz", "dt_us", "k", "tpr", "fpr"}
    assert {float(r["noise_hz"]) for r in table} == {2.0, 10.0}
    png = (tmp_path / "denoise_roc.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_cli_rejects_bad_lists(tmp_path, capsys):
    assert main(["bench", "denoise-roc", "--out-dir", str(tmp_path), "--k", "1,x"]) == 2
    assert "comma-separated" in capsys.readouterr().err
    assert main(["bench", "denoise-roc", "--out-dir", str(tmp_path), "--k", "9"]) == 2


def test_bench_filters_rows_agree_with_dv_processing(capsys):
    """A small run of `evsort bench filters`: rows per cut; same events kept where the rules are the same."""
    pytest.importorskip("dv_processing")
    rc = main(["bench", "filters", "--events", "60000", "--repeat", "1", "--chunk-events", "20000", "--json"])
    assert rc == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["cut"] for r in rows} == {"500 us packets", "20000 ev chunks"}
    kept = {(r["task"], r["implementation"], r["cut"], r["note"]): r["kept"] for r in rows}
    for r in rows:
        assert r["events"] == 60000 and r["seconds"] > 0 and r["mev_per_s"] > 0
    cut = "500 us packets"
    fused = kept[("hot_pixels+stc k=2", "evsort", cut, "fused: stc with hot_pixel_mask")]
    assert fused == kept[("hot_pixels+stc k=2", "evsort", cut, "two stages")] < 60000
    assert fused == kept[("hot_pixels+stc k=2", "evsort", "20000 ev chunks", "fused: stc with hot_pixel_mask")]
    for task in ("hot_pixels", "roi rectangle", "polarity on"):
        ours = [v for (t, impl, c, _), v in kept.items() if t == task and impl == "evsort" and c == cut]
        theirs = [v for (t, impl, c, _), v in kept.items() if t == task and impl == "dv-processing" and c == cut]
        assert ours == theirs, task
    # k = 1: dv-processing's map starts at t = 0 (the simulated stream does too), so it keeps a few more early events
    ba_ours = kept[("stc k=1", "evsort", cut, "own-time map")]
    ba_dv = kept[("stc k=1", "dv-processing", cut, "BackgroundActivityNoiseFilter")]
    assert 0 <= ba_dv - ba_ours < 0.01 * 60000
    assert any("x_dv_ba" in r for r in rows)


def test_simulator_scene_can_be_the_clean_stream(tmp_path, capsys):
    clean = roc.clean_scene("conveyor", objects=1, seed=2)
    clean.validate()
    assert clean.sensor_size == (346, 260) and len(clean) > 10_000
    rc = main(["bench", "denoise-roc", "--out-dir", str(tmp_path), "--scene", "conveyor", "--objects", "1",
               "--noise-hz", "5", "--dt-us", "500,2000", "--k", "2", "--json"])
    assert rc == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 2 and all(0 < r["tpr"] <= 1 and 0 <= r["fpr"] < 1 for r in rows)
    assert main(["bench", "denoise-roc", "--out-dir", str(tmp_path), "--scene", "moon"]) == 2
