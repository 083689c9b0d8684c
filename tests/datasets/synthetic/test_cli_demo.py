"""``evsort simulate``, ``evsort bench simulate`` and the bundled demo recordings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evsort.app.cli.main import main
from evsort.datasets import demo
from evsort.datasets.synthetic import load_truth, simulate, truth_path_for
from evsort.inspection.errors import ConfigError, FormatError
from evsort.inspection.io import open_recording


def test_simulate_writes_the_recording_and_its_truth(tmp_path, capsys):
    out = tmp_path / "rec.aedat4"
    code = main(
        [
            "simulate",
            "--scene",
            "freefall",
            "--objects",
            "2",
            "--seed",
            "3",
            "--out",
            str(out),
            "--noise-hz",
            "0.5",
            "--hot-pixels",
            "1",
            "-p",
            "spin_hz=20",
            "-p",
            "exposure_us=2000,3000",
            "-q",
            "--json",
        ]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["truth"] == str(tmp_path / "rec.truth.json")
    ref = simulate("freefall", objects=2, seed=3, noise_hz=0.5, hot_pixels=1, spin_hz=20, exposure_us=(2000, 3000))
    whole = ref.read_all()
    with open_recording(out) as r:
        got = r.read_all()
    assert got.events == whole.events
    assert summary["events"] == len(whole.events)
    assert len(got.frames) == len(whole.frames) == summary["frames"] > 0
    np.testing.assert_array_equal(got.frames.images, whole.frames.images)
    truth = load_truth(truth_path_for(out))
    assert truth == json.loads(json.dumps(ref.truth))
    assert len(truth["hot_pixels"]) == 1 and truth["noise_hz"] == 0.5
    assert all(o["motion"]["spin_hz"] == 20 for o in truth["objects"])


def test_simulate_to_npz_without_frames(tmp_path):
    out = tmp_path / "beans.npz"
    assert (
        main(
            ["simulate", "--scene", "conveyor", "--objects", "1", "--seed", "4", "--out", str(out), "--no-frames", "-q"]
        )
        == 0
    )
    with open_recording(out) as r:
        got = r.read_all()
    assert got.frames is None or len(got.frames) == 0
    assert len(got.events) > 10_000
    assert (tmp_path / "beans.truth.json").exists()


@pytest.mark.parametrize("args, message", [
    (["--param", "wobble=3"], "unknown parameter"),
    (["--param", "spin_hz"], "KEY=VALUE"),
    (["--scene", "rain"], "unknown scene"),
    ([], "--out is required"),
])
def test_simulate_mistakes_are_one_line(args, message, capsys):
    code = main(["simulate", "--objects", "1", *args] + (["--out", "/tmp/never-written.aedat4"] if args else []))
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and message in err and err.startswith("evsort: error:")


def test_list_params(capsys):
    assert main(["simulate", "--scene", "conveyor", "--list-params"]) == 0
    out = capsys.readouterr().out
    assert "belt_speed_m_s" in out and "per object" in out


def test_bench_simulate_rows(capsys):
    assert main(["bench", "simulate", "--objects", "1", "--scene", "freefall", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["task"] == "simulate-freefall" and rows[0]["events"] > 0 and rows[0]["objects"] == 1


@pytest.mark.parametrize("name", ["freefall", "conveyor"])
def test_bundled_demo_recordings(name):
    path = demo.path(name)
    assert path.suffix == ".aedat4" and path.stat().st_size < 4.5e6
    truth = load_truth(demo.truth_path(name))
    assert truth["scene"] == name and truth["duration_us"] <= 2_000_000
    with open_recording(path) as r:
        assert (r.width, r.height) == tuple(truth["sensor"])
        whole = r.read_all()
    ev = whole.events
    assert len(ev) > 100_000 and len(whole.frames) >= 10
    assert ev.t[-1] <= truth["duration_us"]
    # the demo is what make_demo.py makes: its first objects' events are where the truth says
    for o in truth["objects"]:
        a, b = o["t_fully_visible_us"]
        tr = np.array(o["track"], dtype=float)
        w = ev.time_slice((a + b) // 2, (a + b) // 2 + 1000)
        cx = np.interp((a + b) // 2 + 500, tr[:, 0], tr[:, 1])
        cy = np.interp((a + b) // 2 + 500, tr[:, 0], tr[:, 2])
        near = (np.abs(w.x - cx) < 45) & (np.abs(w.y - cy) < 45)
        assert near.sum() > 200
    labels = {o["label"] for o in truth["objects"]}
    assert labels == set(truth["classes"])


def test_demo_path_errors():
    with pytest.raises(ConfigError, match="no demo recording"):
        demo.path("rain")


def test_load_truth_errors(tmp_path):
    bad = tmp_path / "x.truth.json"
    bad.write_text("{nope")
    with pytest.raises(FormatError, match="line 1"):
        load_truth(bad)
    bad.write_text('{"scene": "freefall"}')
    with pytest.raises(FormatError, match="missing"):
        load_truth(bad)
    assert truth_path_for(tmp_path / "a.b.aedat4").name == "a.b.truth.json"
