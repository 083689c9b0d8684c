"""Every method trains on a tiny set, saves, loads back to the same scores, and classifies in a stage."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.datasets.classify import evaluate, split_dataset, train
from evsort.datasets.objects_h5 import ObjectDataset
from evsort.inspection.errors import ConfigError
from evsort.inspection.models import load_model, read_model_file
from evsort.inspection.registry import registry
from evsort.inspection.stages import StageKind, StreamContext
from evsort.plugins.classifiers.training import TrainOptions

from .conftest import make_object

# the window and representation each method is smoke-tested with (the tiny objects last 20 ms: windows of 5-10 ms)
SMOKE = {
    "hats_svm": {"window_length_us": 5000},  # the paper's setting: CBW, HATS
    "resnet18": {"representation": "reconstruction", "window": "random", "window_length_us": 10_000},
    "matrixlstm": {},
    "snn_spa": {"window": "full", "lr": 1e-3},
    "snn_surrogate": {"window": "full"},
    "cnn_recency": {},
}


@pytest.fixture(scope="module")
def trained(tiny_dataset, tmp_path_factory):
    import torch

    torch.set_num_threads(1)
    out = {}
    d = tmp_path_factory.mktemp("models")
    for method, kw in SMOKE.items():
        opts = TrainOptions(
            method, epochs=3, batch_size=8, lr=kw.pop("lr", 3e-3), seed=1, **kw, command=f"test {method}"
        )
        path = d / f"{method}.safetensors"
        clf, report = train(tiny_dataset, opts, out=path)
        out[method] = (clf, report, path)
    return out


@pytest.mark.parametrize("method", list(SMOKE))
def test_method_trains_saves_and_loads_to_the_same_scores(trained, tiny_dataset, method):
    clf, report, path = trained[method]
    # per class of 20: 0.72 * 20 = 14.4 -> 14 train, 0.08 * 20 = 1.6 -> 2 validation, the rest (4) test
    assert report["split"]["counts"] == [28, 4, 8]
    assert 0.0 <= report["test"]["accuracy"] <= 1.0 and report["test"]["samples"] == 8
    mf = read_model_file(path, tensors=False)
    meta = mf.metadata
    assert meta["method"] == method and meta["classes"] == ["blob", "ring"]
    assert meta["input"]["roi_size"] == 16 and "window" in meta["input"] and meta["input"]["shape"]
    assert meta["dataset"]["fingerprint"] and meta["training"]["command"] == f"test {method}"
    assert meta["metrics"]["test"]["accuracy"] == report["test"]["accuracy"]
    loaded = load_model(path)
    assert type(loaded) is type(clf)
    samples = list(ObjectDataset(tiny_dataset).subset(np.arange(6)))
    np.testing.assert_allclose(loaded.predict_scores(samples), clf.predict_scores(samples), rtol=1e-5, atol=1e-6)
    s = loaded.predict_scores(samples)
    assert s.shape == (6, 2)
    np.testing.assert_allclose(s.sum(axis=1), 1.0, rtol=1e-6)
    labels, conf = loaded.predict(samples)
    assert labels.tolist() == s.argmax(1).tolist() and np.allclose(conf, s.max(1))


def test_evaluate_uses_the_held_out_split_of_the_training_set(trained, tiny_dataset):
    _, report, path = trained["hats_svm"]
    res = evaluate(tiny_dataset, path)
    assert res["split"] == "test" and res["samples"] == 8
    assert set(res) >= {"accuracy", "classes", "confusion", "samples", "per_class"}
    assert res["accuracy"] == report["test"]["accuracy"]
    assert evaluate(tiny_dataset, path, split="all")["samples"] == 40


def test_easy_classes_are_learnt(trained):
    # blob vs ring is separable at a glance: the SVM on histograms and SPA get it right in 3 epochs
    # (the deep networks need more than 3 epochs of 28 samples; their accuracy is not asserted here)
    assert trained["hats_svm"][1]["test"]["accuracy"] == 1.0
    assert trained["snn_spa"][1]["test"]["accuracy"] == 1.0


def test_same_seed_gives_the_same_model(tiny_dataset, tmp_path):
    import torch

    torch.set_num_threads(1)
    _a, _ = train(tiny_dataset, TrainOptions("cnn_recency", epochs=1, seed=3), out=tmp_path / "a.safetensors")
    _b, _ = train(tiny_dataset, TrainOptions("cnn_recency", epochs=1, seed=3), out=tmp_path / "b.safetensors")
    ta, tb = read_model_file(tmp_path / "a.safetensors").tensors, read_model_file(tmp_path / "b.safetensors").tensors
    assert ta.keys() == tb.keys() and all(np.array_equal(ta[k], tb[k]) for k in ta)


def test_split_is_stratified_and_seeded():
    labels = np.repeat([0, 1, 2, 3], 50)
    s = split_dataset(labels, seed=5)
    assert [len(s.train), len(s.val), len(s.test)] == [144, 16, 40]
    assert all(np.bincount(labels[s.test]).tolist() == [10] * 4 for _ in [0])
    assert np.array_equal(split_dataset(labels, seed=5).test, s.test)
    assert not np.array_equal(split_dataset(labels, seed=6).test, s.test)


def test_classifier_stage_decides_and_refuses_another_roi(trained):
    _, _, path = trained["hats_svm"]
    cls = registry.get("hats_svm")
    assert cls.kind is StageKind.CLASSIFIER
    stage = cls({"model": str(path), "unsure_below": 0.0})
    stage.setup(StreamContext(64, 64))
    rng = np.random.default_rng(9)
    d = stage.process(make_object(rng, 7, "ring"))
    assert d.object_id == 7 and d.label in ("blob", "ring") and set(d.scores) == {"blob", "ring"}
    assert d.confidence == max(d.scores.values())
    sure = cls({"model": str(path), "unsure_below": 1.0})
    assert sure.process(make_object(rng, 8, "ring")).label is None  # a softmax of margins never reaches 1 exactly
    with pytest.raises(ConfigError, match="ROI 16x16.*ROI 20x20"):
        stage.process(make_object(rng, 9, "ring", roi=20))


def test_stage_refuses_a_model_of_another_method_and_no_model(trained):
    _, _, path = trained["snn_spa"]
    with pytest.raises(ConfigError, match="is a snn_spa model"):
        registry.get("hats_svm")({"model": str(path)}).setup(StreamContext(64, 64))
    with pytest.raises(ConfigError, match="no model file"):
        registry.get("resnet18")().setup(StreamContext(64, 64))


def test_too_few_classes_or_samples_are_refused(tmp_path, tiny_dataset):
    from evsort.datasets.objects_h5 import ObjectDatasetWriter

    rng = np.random.default_rng(0)
    p = tmp_path / "one.h5"
    with ObjectDatasetWriter(p, 16, (64, 64), class_names=["blob"]) as w:
        for i in range(4):
            w.append(make_object(rng, i, "blob"))
    with pytest.raises(ConfigError, match="at least two classes"):
        train(p, TrainOptions("hats_svm", representation="histogram", window="full"))
    with pytest.raises(ConfigError, match="unknown representation 'hat'"):
        train(tiny_dataset, TrainOptions("resnet18", representation="hat"))


@pytest.mark.parametrize(
    "representation, params, shape",
    [
        ("histogram", {}, (2, 16, 16)),
        ("time_surface", {}, (2, 16, 16)),
        ("recency", {}, (1, 16, 16)),
        ("voxel_grid", {"n_bins": 3}, (3, 16, 16)),
        ("reconstruction", {}, (1, 16, 16)),
        ("hats", {}, (2, 18, 18)),  # 6 x 6 cells of 3 x 3 bins (16 px rounds up to 6 cells)
        ("frames", {}, (1, 16, 16)),
        ("spikes", {"bins": 4, "pool": 2}, (4, 8, 8)),
    ],
)
def test_every_representation_gives_its_shape_for_full_and_empty_samples(representation, params, shape):
    from evsort.plugins.classifiers import inputs

    spec = inputs.default_spec(16, representation, "cbw", length_us=5000, params=params)
    rng = np.random.default_rng(2)
    x = inputs.make_inputs([make_object(rng, 1, "ring"), make_object(rng, 2, "blob", n=0)], spec)
    assert x.shape == (2, *shape) and x.dtype == np.float32
    assert np.isfinite(x).all() and np.abs(x[0]).max() > 0
    assert inputs.input_shape(spec) == shape


def test_windows_pick_spans_of_the_given_length_inside_the_visible_span():
    from evsort.plugins.classifiers import inputs

    s = make_object(np.random.default_rng(3), 4, "ring")
    a, b = s.fully_visible_us
    for kind in ("cbw", "random"):
        t0, t1 = inputs.window_span(s, {"kind": kind, "length_us": 5000, "seed": 1})
        assert t1 - t0 == 5000 and a <= t0 <= b
    assert inputs.window_span(s, {"kind": "random", "length_us": 5000, "seed": 1}) == inputs.window_span(
        s, {"kind": "random", "length_us": 5000, "seed": 1}
    )
    assert inputs.window_span(s, {"kind": "full"})[0] == a
    with pytest.raises(ConfigError, match="unknown window kind"):
        inputs.window_span(s, {"kind": "best"})
    with pytest.raises(ConfigError, match="epochs"):
        TrainOptions("resnet18", epochs=0)


def test_a_torch_model_without_torch_is_one_clear_error(monkeypatch):
    """Where torch is not installed (the desktop bundle), a torch model says so instead of a traceback."""
    import sys

    from evsort.inspection.errors import ConfigError
    from evsort.plugins.classifiers.methods import require_torch

    monkeypatch.setitem(sys.modules, "torch", None)  # what `import torch` meets when it is not installed
    with pytest.raises(ConfigError, match=r"needs torch.*\[ml\]"):
        require_torch()
