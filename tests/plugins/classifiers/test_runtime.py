"""The inference runtimes (onnxruntime, torch) agree, fall back cleanly, and MatrixLSTM's numba LSTM equals torch's."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from torch import nn

from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events
from evsort.inspection.models import load_model
from evsort.plugins.classifiers import runtime
from evsort.plugins.classifiers.methods import softmax, untrained_classifier
from evsort.plugins.classifiers.nets import build_network, pixel_sequences

from .conftest import ROI, make_object

HYPER = {
    "resnet18": {"in_channels": 2, "num_classes": 3},
    "cnn_recency": {"in_channels": 1, "num_classes": 3},
    "snn_surrogate": {"in_side": 16, "num_classes": 3},
}
SHAPE = {"resnet18": (2, 16, 16), "cnn_recency": (1, 16, 16), "snn_surrogate": (12, 16, 16)}


def trained_like(kind: str) -> nn.Module:
    """A network whose batch norms do something (trained-like statistics), so folding them is exercised."""
    torch.manual_seed(0)
    net = build_network(kind, HYPER[kind])
    for m in net.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            nn.init.uniform_(m.weight, 0.5, 1.5)
            nn.init.uniform_(m.bias, -0.2, 0.2)
    return net.eval()


def random_events(rng, n: int, roi: int) -> Events:
    return Events(
        np.sort(rng.integers(0, 20_000, n)),
        rng.integers(0, roi, n),
        rng.integers(0, roi, n),
        rng.choice(np.array([-1, 1], np.int8), n),
        roi,
        roi,
    )


@pytest.mark.parametrize("kind", list(HYPER))
def test_onnxruntime_and_torch_give_the_network_s_outputs(kind):
    pytest.importorskip("onnxruntime")
    net = trained_like(kind)
    x = np.random.default_rng(1).random((3, *SHAPE[kind]), dtype=np.float32)
    if kind == "snn_surrogate":
        x = (x > 0.6).astype(np.float32)  # spike tensors
    with torch.inference_mode():
        reference = net(torch.from_numpy(x)).numpy()
    onnx_runner = runtime.make_runner(net, SHAPE[kind], "onnxruntime")
    torch_runner = runtime.make_runner(net, SHAPE[kind], "torch")
    assert isinstance(onnx_runner, runtime.OnnxRunner) and isinstance(torch_runner, runtime.TorchRunner)
    for runner in (onnx_runner, torch_runner):
        np.testing.assert_allclose(runner(x), reference, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(runner(x[:1]), reference[:1], rtol=1e-4, atol=1e-4)  # the batch axis is dynamic
    assert onnx_runner(x[:0]).shape == (0, 3)


@pytest.mark.parametrize("method", ["resnet18", "matrixlstm", "cnn_recency", "snn_surrogate"])
def test_classifier_scores_are_the_same_in_both_runtimes(method, monkeypatch):
    pytest.importorskip("onnxruntime")
    rng = np.random.default_rng(3)
    samples = [make_object(rng, i, ("blob", "ring")[i % 2]) for i in range(3)]
    scores = {}
    for name in ("onnxruntime", "torch"):
        monkeypatch.setenv(runtime.RUNTIME_ENV, name)
        clf = untrained_classifier(method, ROI, ["a", "b", "c"])
        clf.prepare()
        assert clf.runner().name == name
        scores[name] = clf.predict_scores(samples)
    np.testing.assert_allclose(scores["onnxruntime"], scores["torch"], atol=1e-4)
    # and both are the torch network's own softmax (no runtime at all)
    clf = untrained_classifier(method, ROI, ["a", "b", "c"])
    with torch.inference_mode():
        x = clf.batch_input(samples)
        own = softmax(clf.runner_network()(torch.from_numpy(x)).double().numpy())
    if method == "cnn_recency":
        own = own.reshape(len(samples), -1, 3).mean(axis=1)
    np.testing.assert_allclose(scores["torch"], own, atol=1e-4)


def test_auto_falls_back_to_torch_and_an_explicit_missing_runtime_is_one_error(monkeypatch):
    net = trained_like("cnn_recency")
    monkeypatch.setattr(runtime, "_onnx_importable", lambda: False)
    assert isinstance(runtime.make_runner(net, SHAPE["cnn_recency"], "auto"), runtime.TorchRunner)
    with pytest.raises(ConfigError, match="onnx and onnxruntime packages are not installed"):
        runtime.make_runner(net, SHAPE["cnn_recency"], "onnxruntime")
    monkeypatch.setenv(runtime.RUNTIME_ENV, "tensorrt")
    with pytest.raises(ConfigError, match="inference runtime 'tensorrt'.*auto, onnxruntime, torch"):
        runtime.make_runner(net, SHAPE["cnn_recency"])


def test_an_export_failure_falls_back_to_torch_under_auto(monkeypatch):
    pytest.importorskip("onnxruntime")

    def broken_export(*args, **kwargs):
        raise RuntimeError("unsupported operator")

    monkeypatch.setattr(torch.onnx, "export", broken_export)
    net = trained_like("cnn_recency")
    assert isinstance(runtime.make_runner(net, SHAPE["cnn_recency"], "auto"), runtime.TorchRunner)
    with pytest.raises(ConfigError, match="cannot run CompactCNN: unsupported operator"):
        runtime.make_runner(net, SHAPE["cnn_recency"], "onnxruntime")


def test_a_saved_model_loads_and_runs_in_onnxruntime_without_unpickling(tmp_path, monkeypatch):
    pytest.importorskip("onnxruntime")
    clf = untrained_classifier("resnet18", ROI, ["a", "b"])
    path = clf.save(tmp_path / "r.safetensors")
    sample = make_object(np.random.default_rng(0), 0, "blob")
    expected = clf.predict_scores([sample])

    def refuse(*args, **kwargs):
        raise AssertionError("a model load unpickled something")

    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "Unpickler", refuse)
    monkeypatch.setattr(torch, "load", refuse)
    monkeypatch.setenv(runtime.RUNTIME_ENV, "onnxruntime")
    loaded = load_model(path)
    loaded.prepare()
    assert loaded.runner().name == "onnxruntime"
    np.testing.assert_allclose(loaded.predict_scores([sample]), expected, atol=1e-4)


def test_numba_lstm_gives_torch_s_packed_lstm_states(monkeypatch):
    """The inference surface (numba LSTM) equals the training one (torch's packed LSTM), truncation included."""
    monkeypatch.setenv(runtime.RUNTIME_ENV, "torch")
    rng = np.random.default_rng(5)
    torch.manual_seed(2)
    clf = untrained_classifier("matrixlstm", ROI, ["a", "b"])
    net = clf.net
    net.max_per_pixel = 4  # many pixels have more events than that: the last 4 must be the ones kept
    for p in net.lstm.parameters():  # weights large enough that the gates saturate differently per step
        nn.init.uniform_(p, -1.5, 1.5)
    clf._lstm_weights = None
    batch = [random_events(rng, 900, ROI), random_events(rng, 0, ROI), random_events(rng, 40, ROI)]
    _, lengths, _ = pixel_sequences(batch, ROI, 1000)
    assert lengths.max() > 4  # truncation happens
    from evsort.plugins.classifiers._lstm import lstm_surfaces

    with torch.inference_mode():
        expected = net.surface(batch).numpy()
    got = lstm_surfaces(batch, ROI, net.max_per_pixel, clf.lstm_weights())
    assert got.shape == (3, 3, ROI, ROI) and np.abs(got[1]).max() == 0
    assert np.count_nonzero(np.abs(got).sum(1)) == np.count_nonzero(np.abs(expected).sum(1)) > 0
    np.testing.assert_allclose(got, expected, atol=1e-5)


def test_the_simd_sigmoid_and_tanh_hold_1e_7_over_the_whole_float_range():
    from evsort.plugins.classifiers._lstm import _sigmoid, _tanh

    extremes = [-1e30, -100.0, -88.0, 0.0, 88.0, 100.0, 1e30]
    x = np.concatenate([np.linspace(-30, 30, 20_001), extremes]).astype(np.float32)
    out, tmp, bits = np.empty_like(x), np.empty_like(x), np.empty(x.shape, np.int32)
    x64 = x.astype(np.float64)
    _sigmoid(x, out, tmp, bits, x.shape[0])
    np.testing.assert_allclose(out, 0.5 * (1 + np.tanh(x64 / 2)), atol=2e-7)
    _tanh(x, out, tmp, bits, x.shape[0])
    np.testing.assert_allclose(out, np.tanh(x64), atol=2e-7)
    assert np.isfinite(out).all()


def test_loads_of_one_model_file_share_one_runner_until_the_file_changes(tmp_path, monkeypatch):
    monkeypatch.setenv(runtime.RUNTIME_ENV, "torch")
    path = untrained_classifier("cnn_recency", ROI, ["a", "b"]).save(tmp_path / "c.safetensors")
    first, second = load_model(path), load_model(path)
    assert first.runner() is second.runner()  # a batch run's next pipeline does not export again
    sample = make_object(np.random.default_rng(0), 0, "blob")
    before = first.predict_scores([sample])
    other = untrained_classifier("cnn_recency", ROI, ["a", "b"])
    with torch.no_grad():
        other.net.fc.bias.copy_(torch.tensor([5.0, -5.0]))  # other weights, same file name and size
    other.save(path)
    third = load_model(path)
    assert third.runner() is not first.runner()
    assert third.predict_scores([sample])[0, 0] > before[0, 0]
    monkeypatch.setenv(runtime.RUNTIME_ENV, "auto")  # another runtime is another runner
    assert load_model(path).runner() is not third.runner()
