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
