"""``evsort train`` / ``evaluate`` / ``experiment`` / ``bench classifiers`` on a tiny data set."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from evsort.app.cli.main import main

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "plugins" / "classifiers"))
from conftest import write_tiny  # noqa: E402  (the classifier tests' tiny data set)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_tiny(tmp_path_factory.mktemp("cli") / "tiny.h5")


@pytest.fixture(autouse=True)
def one_thread():
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_train_then_evaluate_json_and_png(tiny, tmp_path, capsys):
    model = tmp_path / "m.safetensors"
    assert main(["train", str(tiny), "--method", "hats_svm", "--window-us", "5000", "--out", str(model), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["model"] == str(model) and report["test"]["samples"] == 8
    assert main(["evaluate", str(tiny), "--model", str(model), "--json", "--out", str(tmp_path / "ev")]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) >= {"accuracy", "classes", "confusion", "samples"}
    assert res["classes"] == ["blob", "ring"] and res["samples"] == 8 and res["accuracy"] == report["test"]["accuracy"]
    assert (tmp_path / "ev" / "confusion.png").stat().st_size > 0
    assert json.loads((tmp_path / "ev" / "confusion.json").read_text())["confusion"] == res["confusion"]
    # the training command is recorded in the model
    from evsort.inspection.models import read_model_file

    assert "train" in read_model_file(model, tensors=False).metadata["training"]["command"]


def _mislabelled(path, wrong: set[int], n: int = 20):
    """Tiny objects (other draws than the training set's) whose labels at ``wrong`` name the other class."""
    import dataclasses

    import numpy as np
    from conftest import CLASSES, ROI, make_object

    from evsort.datasets.objects_h5 import ObjectDatasetWriter

    rng = np.random.default_rng(5)
    with ObjectDatasetWriter(path, ROI, (64, 64), class_names=CLASSES, generator={"builder": "tests", "seed": 5}) as w:
        for i in range(n):
            drawn = CLASSES[i % 2]
            label = CLASSES[(i + 1) % 2] if i in wrong else drawn
            w.append(dataclasses.replace(make_object(rng, i, drawn), label=label))
    return path


def test_evaluate_on_a_whole_set_lists_its_errors_and_the_interval(tiny, tmp_path, capsys):
    model = tmp_path / "m.safetensors"
    assert main(["train", str(tiny), "--method", "hats_svm", "--window-us", "5000", "--out", str(model), "--json"]) == 0
    capsys.readouterr()
    other = _mislabelled(tmp_path / "other.h5", {3, 8})
    assert main(["evaluate", str(other), "--model", str(model), "--split", "all", "--errors", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    # a set the model was not trained on: every sample, and exactly the two mislabelled ones wrong
    assert res["split"] == "all" and res["samples"] == 20 and res["accuracy"] == 0.9
    assert res["ci95"] == pytest.approx([0.6990, 0.9721], abs=1e-4)  # Wilson, 18 / 20
    assert [(w["index"], w["true"], w["predicted"]) for w in res["misclassified"]] == [
        (3, "blob", "ring"),
        (8, "ring", "blob"),
    ]
    assert all(0.5 <= w["confidence"] <= 1.0 for w in res["misclassified"])
    assert res["per_sample"]["indices"] == list(range(20))
    # the same in words
    assert main(["evaluate", str(other), "--model", str(model), "--split", "all", "--errors"]) == 0
    out = capsys.readouterr().out
    assert "accuracy 90.00 % (95 % Wilson interval 69.90-97.21 %) on 20 samples (all split)" in out
    assert "2 misclassified:" in out and "sample 3: blob called ring" in out and "sample 8: ring called blob" in out
    # without --errors nothing per sample
    assert main(["evaluate", str(other), "--model", str(model), "--split", "all", "--json"]) == 0
    assert "misclassified" not in json.loads(capsys.readouterr().out)


def test_train_of_a_torch_method_prints_one_line(tiny, tmp_path, capsys):
    model = tmp_path / "r.safetensors"
    args = ["train", str(tiny), "-m", "cnn_recency", "--epochs", "1", "--out", str(model)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{model}: cnn_recency on recency (full), test accuracy") and "1 epochs" in out


@pytest.mark.parametrize(
    "args, message",
    [
        (["train", "{tiny}", "--method", "svm", "--out", "{tmp}/x.safetensors"], "unknown classifier method 'svm'"),
        (["train", "{tiny}", "-m", "resnet18", "--window", "best", "--out", "{tmp}/x.safetensors"], "--window 'best'"),
        (
            ["train", "{tiny}", "-m", "resnet18", "--param", "oops", "--out", "{tmp}/x.safetensors"],
            "expected KEY=VALUE",
        ),
        (["evaluate", "{tiny}", "--model", "{tiny}"], "not an evsort model file"),
        (["evaluate", "{tiny}", "--model", "{tmp}/missing.safetensors"], "no such model file"),
        (["experiment", "table9", "--balls", "{tiny}", "--out", "{tmp}/o"], "unknown experiment 'table9'"),
    ],
)
def test_mistakes_give_one_line_and_exit_2(tiny, tmp_path, capsys, args, message):
    argv = [a.format(tiny=tiny, tmp=tmp_path) for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_bench_classifiers_json(tiny, capsys):
    assert (
        main(
            [
                "bench",
                "classifiers",
                "--dataset",
                str(tiny),
                "-n",
                "2",
                "--repeat",
                "1",
                "--method",
                "hats_svm",
                "--method",
                "snn_spa",
                "--json",
            ]
        )
        == 0
    )
    rows = json.loads(capsys.readouterr().out)
    assert [r["method"] for r in rows] == ["hats_svm", "snn_spa"]
    assert [r["runtime"] for r in rows] == ["numpy", "numpy"]
    # HATS + SVM also times the classifier step on samples that cbw + hats stages fed (the reuse path)
    assert 0 < rows[0]["classifier_after_stages_ms"] and "classifier_after_stages_ms" not in rows[1]
    # and on samples carrying their CBW contrast curve (the lagged tracker's): only the HATS + SVM path reads it
    assert 0 < rows[0]["with_carried_curve_cpu_ms"] and "with_carried_curve_ms" not in rows[1]


def test_bench_classifiers_times_both_runtimes_of_a_torch_model(tiny, capsys):
    pytest.importorskip("onnxruntime")
    argv = ["bench", "classifiers", "--dataset", str(tiny), "-n", "2", "--repeat", "1", "--method", "cnn_recency"]
    assert main([*argv, "--runtime", "torch", "--runtime", "onnxruntime", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["method"], r["runtime"]) for r in rows] == [("cnn_recency", "torch"), ("cnn_recency", "onnxruntime")]
    assert all(r["ms_per_object"] > 0 and r["prepare_cpu_s"] >= 0 for r in rows)
    assert main([*argv, "--runtime", "tensorrt"]) == 2
    assert all(r["ms_per_object"] > 0 and r["window_and_representation_ms"] > 0 and r["objects"] == 2 for r in rows)
    assert all(r["cpu_ms_per_object"] > 0 and r["window_and_representation_cpu_ms"] >= 0 for r in rows)
