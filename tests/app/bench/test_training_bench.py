"""``evsort bench training``: the rows it reports on the classifiers' tiny set (no timing asserted)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

from evsort.app.bench.training_cli import bench_training  # noqa: E402
from evsort.datasets.objects_h5 import ObjectDataset  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "plugins" / "classifiers"))
from conftest import write_tiny  # noqa: E402  (the classifier tests' tiny data set)


def test_one_row_per_configuration_with_the_training_input_shape(tmp_path):
    ds = ObjectDataset(write_tiny(tmp_path / "tiny.h5", per_class=3))
    idx = np.arange(len(ds))
    configs = [("resnet18", "frames"), ("snn_surrogate", None), ("cnn_recency", None)]
    rows = bench_training(list(ds.subset(idx)), ds.labels[idx], 2, configs, batch=4, repeat=1)
    assert [(r["method"], r["representation"]) for r in rows] == [
        ("resnet18", "frames"), ("snn_surrogate", "spikes"), ("cnn_recency", "recency")]
    by = {r["method"]: r for r in rows}
    assert by["resnet18"]["input_shape"] == [1, 16, 16] and by["resnet18"]["batch"] == 4
    assert by["snn_surrogate"]["input_shape"] == [12, 8, 8]  # 12 bins, 2 x 2 pooling
    assert by["cnn_recency"]["input_shape"] == [1, 16, 16]
    assert by["resnet18"]["parameters"] > 11_000_000 > by["cnn_recency"]["parameters"]
    for r in rows:
        assert r["forward_cpu_s"] >= 0 and r["backward_and_step_cpu_s"] >= 0 and r["samples_per_cpu_s"] > 0
