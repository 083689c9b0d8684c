"""``evsort dataset info | split`` on hand-made files, and clean errors."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from evsort.app.cli.main import main
from evsort.datasets.objects_h5 import ObjectDataset, ObjectDatasetWriter


@pytest.fixture
def data_file(tmp_path, sample_factory):
    rng = np.random.default_rng(5)
    path = tmp_path / "balls.h5"
    labels = ("rings_0", "rings_1", "rings_2", "rings_3")
    with ObjectDatasetWriter(path, 60, (346, 260), class_names=labels, generator={"scene": "balls", "seed": 9}) as w:
        for i in range(103):
            s = sample_factory(rng, i, labels=labels)
            s.label = labels[i % 4] if i < 100 else "rings_0"
            w.append(s)
    return path


def test_info_json_reports_counts_and_metadata(data_file, capsys):
    assert main(["dataset", "info", str(data_file), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["samples"] == 103 and d["roi_size"] == 60 and d["sensor_size"] == [346, 260]
    assert d["class_counts"] == {"rings_0": 28, "rings_1": 25, "rings_2": 25, "rings_3": 25}
    assert d["generator"] == {"scene": "balls", "seed": 9} and d["complete"] is True
    ds = ObjectDataset(data_file)
    assert d["events"] == int(ds.event_counts.sum()) and d["events_per_sample"]["max"] == int(ds.event_counts.max())
    assert main(["dataset", "info", str(data_file)]) == 0  # the rich panel
    assert "rings_0: 28" in capsys.readouterr().out


def test_info_of_one_sample_and_bad_index(data_file, capsys):
    assert main(["dataset", "info", str(data_file), "--sample", "4", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["label"] == "rings_0" and d["events"] == ObjectDataset(data_file)[4].n_events
    assert main(["dataset", "info", str(data_file), "--sample", "103"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("evsort: error:") and "no sample 103" in err and len(err.strip().splitlines()) == 1


def test_info_of_foreign_files_fails_cleanly(tmp_path, capsys):
    foreign = tmp_path / "other.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.arange(4)
    assert main(["dataset", "info", str(foreign)]) == 2
    err = capsys.readouterr().err
    assert "other.h5" in err and "not an evsort object data set" in err and "Traceback" not in err
    assert main(["dataset", "info", str(tmp_path / "none.h5")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_split_writes_stratified_part_files(data_file, tmp_path, capsys, same_sample):
    out = tmp_path / "parts"
    out.mkdir()
    assert (
        main(
            ["dataset", "split", str(data_file), "--train", "0.8", "--val", "0.1", "--seed", "3", "--out-dir", str(out)]
        )
        == 0
    )
    manifest = json.loads((out / "balls.split.json").read_text())
    whole = ObjectDataset(data_file)
    seen = []
    expected = {"train": {"rings_0": 22, "rings_1": 20, "rings_2": 20, "rings_3": 20},
                "val": {"rings_0": 3, "rings_1": 3, "rings_2": 3, "rings_3": 3},
                "test": {"rings_0": 3, "rings_1": 2, "rings_2": 2, "rings_3": 2}}
    for name in ("train", "val", "test"):
        part = ObjectDataset(out / f"balls.{name}.h5")
        assert part.class_counts() == expected[name]
        assert part.generator["split"]["part"] == name and part.generator["seed"] == 9
        rows = manifest["parts"][name]["rows"]
        assert len(rows) == len(part)
        for k in (0, len(part) - 1):
            same_sample(whole[rows[k]], part[k])
        seen += rows
    assert sorted(seen) == list(range(103))
    # the same seed gives the same split; another seed another one
    again = tmp_path / "again"
    again.mkdir()
    main(["dataset", "split", str(data_file), "--seed", "3", "--out-dir", str(again)])
    assert json.loads((again / "balls.split.json").read_text())["parts"] == manifest["parts"]
    other = tmp_path / "other"
    other.mkdir()
    main(["dataset", "split", str(data_file), "--seed", "4", "--out-dir", str(other)])
    assert (
        json.loads((other / "balls.split.json").read_text())["parts"]["train"]["rows"]
        != manifest["parts"]["train"]["rows"]
    )
    capsys.readouterr()
    assert main(["dataset", "split", str(data_file), "--train", "0.9", "--val", "0.2", "--out-dir", str(out)]) == 2
    assert "add up to at most 1" in capsys.readouterr().err


def test_make_rejects_unknown_scene(tmp_path, capsys):
    assert main(["dataset", "make", "--scene", "apples", "--out", str(tmp_path / "a.h5")]) == 2
    assert "unknown data-set scene 'apples'" in capsys.readouterr().err


def test_cut_recording_files_with_truth(tmp_path, capsys, same_sample):
    from evsort.datasets.cropping import crop_recording
    from evsort.datasets.synthetic import simulate

    rec = simulate(scene="freefall", objects=2, seed=11)
    rec.write(tmp_path / "drop.npz")
    out = tmp_path / "cut.h5"
    assert main(["dataset", "cut", str(tmp_path / "drop.npz"), "--out", str(out)]) == 0
    assert "wrote 2 samples" in capsys.readouterr().out
    ds = ObjectDataset(out)
    assert ds.roi_size == 60 and ds.class_names == ["rings_0", "rings_1", "rings_2", "rings_3"]
    direct = sorted(crop_recording(rec, 60, source=str(tmp_path / "drop.npz"), min_events=1), key=lambda s: s.object_id)
    got = sorted(ds, key=lambda s: s.object_id)
    assert len(got) == len(direct) == 2
    for a, b in zip(direct, got):
        same_sample(a, b)
    # a recording without its truth file is reported cleanly
    (tmp_path / "drop.truth.json").unlink()
    assert main(["dataset", "cut", str(tmp_path / "drop.npz"), "--out", str(out)]) == 2
    assert "drop.truth.json" in capsys.readouterr().err


def test_bench_dataset_prints_rows(capsys):
    assert main(["bench", "dataset", "-n", "20", "--events", "500", "--repeat", "1", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["task"] for r in rows} == {
        f"dataset {k} ({c})" for k in ("write", "sequential read", "random read") for c in ("gzip", "lzf")
    }
    assert all(r["events"] == 20 * 500 and r["seconds"] > 0 for r in rows)
