"""``snn_surrogate`` with ``polarity``: OFF and ON spikes as two input channels; the default stays polarity-agnostic."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.datasets.classify import train
from evsort.datasets.experiment import TABLES
from evsort.datasets.objects_h5 import ObjectDataset
from evsort.inspection.events import Events
from evsort.inspection.models import load_model
from evsort.inspection.objects import ObjectSample
from evsort.plugins.classifiers import inputs
from evsort.plugins.classifiers.methods import get_method
from evsort.plugins.classifiers.training import TrainOptions

ROI = 16


def _sample(polarity: int) -> ObjectSample:
    """Ten events of one polarity at pixel (x 3, y 4), one every 100 µs over [0, 1000)."""
    t = np.arange(0, 1000, 100, dtype=np.int64)
    ev = Events(t, np.full(10, 3), np.full(10, 4), np.full(10, polarity, np.int8), ROI, ROI)
    return ObjectSample(0, ROI, ev, 0, 999, np.zeros((1, 5)), fully_visible_us=(0, 1000), source="one pixel")


def _spikes(sample: ObjectSample, **params) -> np.ndarray:
    return inputs.represent(sample.events, sample, {"roi_size": ROI, "representation": "spikes", "params": params})


def test_on_and_off_spikes_reach_different_channels():
    on, off = _sample(1), _sample(-1)
    s_on, s_off = _spikes(on, bins=5, polarity=True), _spikes(off, bins=5, polarity=True)
    assert s_on.shape == s_off.shape == (10, ROI, ROI)
    # step k's OFF spikes in channel 2k, its ON spikes in 2k + 1; two events per 200 µs step, one spike each
    assert s_on[1::2, 4, 3].tolist() == [1.0] * 5 and s_on[0::2].sum() == 0 and s_on.sum() == 5
    assert s_off[0::2, 4, 3].tolist() == [1.0] * 5 and s_off[1::2].sum() == 0 and s_off.sum() == 5
    # pooled: the same, at the pooled pixel (x 1, y 2)
    pooled = _spikes(on, bins=5, polarity=True, pool=2)
    assert pooled.shape == (10, 8, 8) and pooled[1::2, 2, 1].tolist() == [1.0] * 5 and pooled.sum() == 5
    # the default is polarity-agnostic: both give one channel a step, the same spikes
    np.testing.assert_array_equal(_spikes(on, bins=5), _spikes(off, bins=5))
    np.testing.assert_array_equal(_spikes(on, bins=5), s_on[1::2])


def test_the_network_sees_the_two_polarities_apart():
    import torch

    from evsort.plugins.classifiers.nets import build_network

    torch.manual_seed(0)
    net = build_network("snn_surrogate", {"in_side": ROI, "num_classes": 3, "channels": 4, "norm": True,
                                          "in_channels": 2}).eval()
    assert net.conv1.in_channels == 2
    with torch.no_grad():
        net.conv1.weight[:, 0] = 0.0  # the OFF channel's weights: OFF spikes then drive nothing
        net.conv1.weight[:, 1] = 5.0  # ON spikes make both layers fire (one input spike alone is below threshold)
        net.conv2.weight.fill_(1.0)
        on = torch.from_numpy(_spikes(_sample(1), bins=5, polarity=True))[None]
        off = torch.from_numpy(_spikes(_sample(-1), bins=5, polarity=True))[None]
        silent = net(torch.zeros_like(on))
        torch.testing.assert_close(net(off), silent)
        assert not torch.allclose(net(on), silent)


def test_polarity_option_spec_row_and_hyper():
    snn = get_method("snn_surrogate")
    spec = snn.spec(TrainOptions("snn_surrogate", repr_params={"frames": 8, "polarity": True}), 60)
    assert spec["params"] == {"frame": "spikes", "frame_us": 2500, "bins": 12, "pool": 2, "frames": 8,
                              "polarity": True}
    assert snn.hyper(TrainOptions("snn_surrogate", repr_params={"polarity": True}), (24, 30, 30), 4, 60)[
        "in_channels"] == 2
    # the default's model files keep the hyper they had (no "in_channels": old files read it as 1)
    assert "in_channels" not in snn.hyper(TrainOptions("snn_surrogate"), (12, 30, 30), 4, 60)
    row = {r.key: r for r in TABLES["table2"]}["snn_surrogate_polarity"]
    assert row.method == "snn_surrogate" and row.options == {"repr_params": {"frames": 8, "polarity": True}}


@pytest.mark.parametrize(
    ("params", "shape", "in_channels"),
    [({"frames": 3, "polarity": True}, [24, ROI // 2, ROI // 2], 2), ({}, [12, ROI // 2, ROI // 2], 1)],
)
def test_a_model_reloads_to_the_same_scores(tiny_dataset, tmp_path, params, shape, in_channels):
    opts = TrainOptions("snn_surrogate", epochs=2, batch_size=8, lr=3e-3, seed=1, repr_params=params,
                        window_length_us=5000)
    clf, _ = train(tiny_dataset, opts, out=tmp_path / "m.safetensors")
    assert clf.input_spec["shape"] == shape and clf.net.conv1.in_channels == in_channels
    samples = list(ObjectDataset(tiny_dataset).subset(np.arange(6)))
    loaded = load_model(tmp_path / "m.safetensors")
    assert loaded.net.conv1.in_channels == in_channels
    np.testing.assert_allclose(loaded.predict_scores(samples), clf.predict_scores(samples), rtol=1e-4, atol=1e-5)


def test_an_old_model_file_without_in_channels_loads_polarity_agnostic(tiny_dataset, tmp_path):
    """A model file of before the option (its hyper has no ``in_channels``, its weights one input channel)."""
    from evsort.inspection.models import read_model_file

    opts = TrainOptions("snn_surrogate", epochs=1, batch_size=8, seed=2, window_length_us=5000)
    clf, _ = train(tiny_dataset, opts, out=tmp_path / "m.safetensors")
    mf = read_model_file(tmp_path / "m.safetensors")
    assert "in_channels" not in mf.metadata["hyper"] and mf.tensors["conv1.weight"].shape[1] == 1
    samples = list(ObjectDataset(tiny_dataset).subset(np.arange(6)))
    np.testing.assert_allclose(load_model(tmp_path / "m.safetensors").predict_scores(samples),
                               clf.predict_scores(samples), rtol=1e-4, atol=1e-5)
