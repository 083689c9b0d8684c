"""``evsort track`` end to end on a hand-made recording with known object paths."""

import json

import numpy as np

from evsort.app.cli.main import main
from evsort.inspection.events import Events
from evsort.inspection.io import open_writer

PIPE = """
[pipeline]
name = "discs"
packet_us = 500

[[stage]]
use = "meanshift"
[stage.params]
roi_size = 60
min_events = 30
"""


def _discs(path):
    rng = np.random.default_rng(0)
    n = 60_000
    t = np.sort(rng.uniform(0, 100_000, n))
    cx, cy = -30 + 4.0 * t / 1000, np.full(n, 100.0)
    a = rng.uniform(0, 2 * np.pi, n)
    x, y = cx + 20 * np.cos(a), cy + 20 * np.sin(a)
    ok = (x >= 0) & (x < 346)
    ev = Events(
        t[ok].astype(np.int64),
        x[ok].astype(np.uint16),
        y[ok].astype(np.uint16),
        np.where(np.cos(a[ok]) > 0, 1, -1),
        346,
        260,
    )
    with open_writer(path, 346, 260) as w:
        w.write(ev)


def test_track_writes_one_json_line_per_object(tmp_path, capsys):
    rec = tmp_path / "discs.npz"
    _discs(rec)
    cfg = tmp_path / "discs.toml"
    cfg.write_text(PIPE)
    out = tmp_path / "tracks.jsonl"
    assert main(["track", str(rec), "--config", str(cfg), "--out", str(out)]) == 0
    lines = [json.loads(row) for row in out.read_text().splitlines()]
    assert len(lines) == 1
    o = lines[0]
    assert set(o) >= {"object_id", "t_start_us", "t_end_us", "fully_visible_us", "n_events", "roi_size", "track"}
    assert o["roi_size"] == 60
    tr = np.array(o["track"])
    assert tr.shape[1] == 5 and np.all(np.diff(tr[:, 0]) <= 1000)
    a, b = o["fully_visible_us"]
    assert abs(a - 15_000) <= 1000 and abs(b - 86_500) <= 1000
    sel = (tr[:, 0] >= a) & (tr[:, 0] <= b)
    assert np.abs(tr[sel, 1] - (-30 + 4.0 * tr[sel, 0] / 1000)).max() < 2.0
    # handed on when the ROI starts to leave the sensor (x = 316 at 86.5 ms), within a couple of packets
    assert 86_500 <= o["handoff_us"] <= 88_500 and o["t_end_us"] <= o["handoff_us"]


def test_track_without_a_tracker_is_a_clear_error(tmp_path, capsys):
    rec = tmp_path / "discs.npz"
    _discs(rec)
    cfg = tmp_path / "nothing.toml"
    cfg.write_text('[pipeline]\nname = "empty"\n')
    assert main(["track", str(rec), "--config", str(cfg)]) == 2
    assert "no enabled tracker" in capsys.readouterr().err


def _truth(path):
    ts = np.arange(0, 100_001, 1000)
    track = [[int(t), -30 + 4.0 * t / 1000, 100.0] for t in ts]
    truth = {
        "scene": "discs",
        "sensor": [346, 260],
        "duration_us": 100_000,
        "hot_pixels": [],
        "objects": [
            {
                "id": 7,
                "label": "disc",
                "t_in_view_us": [0, 100_000],
                "t_fully_visible_us": [15_000, 86_500],
                "track": track,
                "motion": {},
            },
            {
                "id": 8,
                "label": "ghost",
                "t_in_view_us": [0, 100_000],
                "t_fully_visible_us": [15_000, 86_500],
                "track": [[t, x, 220.0] for t, x, _ in track],
                "motion": {},
            },
        ],
    }
    path.write_text(json.dumps(truth))


def test_dataset_extract_labels_from_truth_and_scores(tmp_path, capsys):
    from evsort.datasets.objects_h5 import ObjectDataset

    rec = tmp_path / "discs.npz"
    _discs(rec)
    cfg = tmp_path / "discs.toml"
    cfg.write_text(PIPE)
    truth = tmp_path / "discs.truth.json"
    _truth(truth)
    ds = tmp_path / "ds.h5"
    assert main(["dataset", "extract", str(rec), "--truth", str(truth), "--config", str(cfg), "--out", str(ds)]) == 0
    d = ObjectDataset(ds)
    assert len(d) == 1 and d[0].label == "disc" and d.roi_size == 60
    assert d[0].events.width == 60
    # scoring: the disc is found, the ghost (no events) is missed
    capsys.readouterr()
    assert main(["track", str(rec), "--config", str(cfg), "--truth", str(truth), "--json"]) == 0
    score = json.loads(capsys.readouterr().out)["score"]
    assert (
        score["truth_objects"] == 2 and score["matched"] == 1 and score["recall"] == 0.5 and score["precision"] == 1.0
    )
    assert score["centre_rms_px"] < 1.0 and score["identity_switches"] == 0


def test_dataset_extract_needs_one_label_source(tmp_path, capsys):
    rec = tmp_path / "discs.npz"
    _discs(rec)
    assert main(["dataset", "extract", str(rec), "--out", str(tmp_path / "x.h5")]) == 2
    assert "exactly one of --truth" in capsys.readouterr().err


def test_dataset_extract_leaves_no_scratch_file(tmp_path):
    rec = tmp_path / "discs.npz"
    _discs(rec)
    cfg = tmp_path / "discs.toml"
    cfg.write_text(PIPE)
    truth = tmp_path / "discs.truth.json"
    _truth(truth)
    out = tmp_path / "out"
    out.mkdir()
    ds = out / "ds.h5"
    assert main(["dataset", "extract", str(rec), "--truth", str(truth), "--config", str(cfg), "--out", str(ds)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["ds.h5"]  # the samples waited in a scratch file, now gone
    assert main(["dataset", "extract", str(rec), "--truth", str(truth), "--config", str(cfg),
                 "--out", str(tmp_path / "nowhere" / "ds.h5")]) == 2
