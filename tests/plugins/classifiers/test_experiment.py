"""Evaluation figures with known answers, the confusion PNG, and the table runner on a tiny set."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from evsort.datasets.experiment import run_experiment
from evsort.inspection.errors import ConfigError
from evsort.plugins.classifiers.evaluation import (
    confusion_matrix,
    draw_confusion,
    far_recall,
    misclassified,
    summary,
    wilson_interval,
)

from .conftest import write_tiny


def test_confusion_and_summary_known_answer():
    y = np.array([0, 0, 0, 1, 1, 2])
    p = np.array([0, 0, 1, 1, 2, 2])
    m = confusion_matrix(y, p, 3)
    assert m.tolist() == [[2, 1, 0], [0, 1, 1], [0, 0, 1]]
    s = summary(m, ["a", "b", "c"])
    assert s["accuracy"] == pytest.approx(4 / 6) and s["samples"] == 6
    assert s["per_class"]["a"] == {"precision": 1.0, "recall": pytest.approx(2 / 3), "support": 3}
    assert s["per_class"]["b"]["precision"] == 0.5 and s["per_class"]["c"]["precision"] == 0.5
    lo, hi = s["ci95"]
    assert (lo, hi) == wilson_interval(4, 6) and lo < 4 / 6 < hi
    # unsure predictions (-1) are not counted
    assert confusion_matrix(np.array([0, 1]), np.array([-1, 1]), 2).tolist() == [[0, 0], [0, 1]]


def test_wilson_interval_known_answers():
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    # narrower with more samples at the same accuracy
    assert wilson_interval(500, 1000)[1] - wilson_interval(500, 1000)[0] < hi - lo
    # all right still leaves room below: 120 / 120 reaches down to 96.9 %, 1000 / 1000 to 99.62 %
    assert wilson_interval(120, 120) == (pytest.approx(0.9690, abs=1e-4), 1.0)
    assert wilson_interval(1000, 1000)[0] == pytest.approx(0.99617, abs=1e-5)


def test_misclassified_lists_the_wrong_samples_in_dataset_order():
    record = {"indices": [7, 2, 5, 9], "true": [0, 1, 1, 0], "predicted": [1, 1, 0, 0]}
    record["confidence"] = [0.6, 0.9, 0.7, 1.0]
    assert misclassified(record, ["white", "borlotti"]) == [
        {"index": 5, "true": "borlotti", "predicted": "white", "confidence": 0.7},
        {"index": 7, "true": "white", "predicted": "borlotti", "confidence": 0.6},
    ]
    del record["confidence"]
    assert misclassified(record, ["white", "borlotti"])[0] == {"index": 5, "true": "borlotti", "predicted": "white"}


def test_far_and_recall_at_a_threshold():
    y = np.array([0, 0, 1, 1])
    scores = np.array([[0.9, 0.1], [0.6, 0.4], [0.8, 0.2], [0.3, 0.7]])
    r = far_recall(y, scores, 0.7)
    # class 0 accepts samples 0 (a positive) and 2 (a negative): recall 1/2, FAR 1/2; class 1 accepts sample 3
    assert r["per_class"][0] == {"recall": 0.5, "far": 0.5}
    assert r["per_class"][1] == {"recall": 0.5, "far": 0.0}
    assert r["unsure"] == 0.25  # sample 1's 0.6 is below the threshold


def test_confusion_png_is_drawn(tmp_path):
    p = draw_confusion(np.array([[5, 1], [0, 6]]), ["white", "borlotti"], tmp_path / "c.png", title="t")
    img = Image.open(p)
    assert img.size[0] > 200 and img.size[1] > 200
    px = np.asarray(img.convert("RGB"))
    assert (px != 255).any()


def test_table1_runs_on_a_tiny_set_and_writes_markdown_json_png(tmp_path, tiny_dataset):
    ood = write_tiny(tmp_path / "ood.h5", per_class=4, seed=9)
    res = run_experiment(
        "table1",
        {"balls": tiny_dataset},
        tmp_path / "out",
        ood={"balls": ood},
        epochs=1,
        command="evsort experiment table1 ...",
    )
    md = (tmp_path / "out" / "table1.md").read_text()
    assert "68.37" in md and "88.69" in md and "evsort experiment table1" in md
    data = json.loads((tmp_path / "out" / "table1.json").read_text())
    assert set(data["rows"]) == {"hats_svm_random", "hats_svm_cbw"}
    cbw = res["rows"]["hats_svm_cbw"]["ours"]["balls"]
    assert cbw["samples"] == 8 and cbw["ood"]["samples"] == 8
    # a 95 % interval around the accuracy, and CBW against the random window on the same 8 test samples
    assert cbw["ci95"][0] <= cbw["accuracy"] <= cbw["ci95"][1] and len(cbw["per_sample"]["indices"]) == 8
    assert "HATS, CBW − HATS, random window" in md and "paired over the same 8 test samples" in md
    assert (tmp_path / "out" / cbw["png"]).exists()
    assert (tmp_path / "out" / "models" / "balls_hats_svm_cbw.safetensors").exists()
    with pytest.raises(ConfigError, match="unknown experiment"):
        run_experiment("table3", {"balls": tiny_dataset}, tmp_path)
    with pytest.raises(ConfigError, match="unknown row"):
        run_experiment("table2", {"balls": tiny_dataset}, tmp_path, only=["svm"])


def test_a_run_on_one_data_set_keeps_the_other_data_sets_result_of_the_same_row(tmp_path, tiny_dataset):
    other = write_tiny(tmp_path / "other.h5", per_class=6, seed=3)
    out = tmp_path / "out"
    run_experiment("table2", {"balls": tiny_dataset, "beans": other}, out, epochs=1, only=["snn_surrogate"])
    first = json.loads((out / "table2.json").read_text())["rows"]["snn_surrogate"]["ours"]
    run_experiment("table2", {"beans": other}, out, epochs=2, only=["snn_surrogate"], command="rerun beans")
    data = json.loads((out / "table2.json").read_text())
    ours = data["rows"]["snn_surrogate"]["ours"]
    assert set(ours) == {"balls", "beans"}
    assert ours["balls"] == first["balls"]  # untouched
    assert ours["beans"]["epochs_run"] == 2 and ours["beans"]["dataset"] == str(other)
    md = (out / "table2.md").read_text()
    assert "balls: ours %" in md and "beans: ours %" in md and "rerun beans" in md
    # each result names its data set file, balls first
    balls_line = md.index("Surrogate-gradient SNN (ours), balls (tiny.h5):")
    assert balls_line < md.index("Surrogate-gradient SNN (ours), beans (other.h5):")
