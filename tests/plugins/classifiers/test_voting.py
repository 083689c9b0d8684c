"""Voting over frames spread over the span: where the frames are cut, what the vote is, the options' defaults."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.datasets.classify import train
from evsort.datasets.experiment import TABLES
from evsort.datasets.objects_h5 import ObjectDataset
from evsort.inspection.events import Events
from evsort.inspection.models import load_model
from evsort.inspection.objects import ObjectSample
from evsort.plugins.classifiers import methods
from evsort.plugins.classifiers.methods import get_method, vote_frames
from evsort.plugins.classifiers.training import TrainOptions

ROI = 16


def _timed_sample() -> ObjectSample:
    """One event every 10 µs over [0, 8000): those in the middle 500 µs of each quarter at pixel (x = quarter, y = 0),
    all the others at (x = quarter, y = 5)."""
    t = np.arange(0, 8000, 10, dtype=np.int64)
    part = t // 2000
    centre = (t - 2000 * part >= 750) & (t - 2000 * part < 1250)  # 50 events in [750, 1250) of each quarter
    x = part.astype(np.int64)
    y = np.where(centre, 0, 5).astype(np.int64)
    ev = Events(t, x, y, np.ones(len(t), np.int8), ROI, ROI)
    return ObjectSample(0, ROI, ev, 0, 7990, np.zeros((1, 5)), fully_visible_us=(0, 7991), source="timed")


def test_frames_of_frame_us_lie_at_the_middle_of_each_part():
    s = _timed_sample()
    spec = {"roi_size": ROI, "params": {"frames": 4, "frame": "histogram", "frame_us": 500}}
    f = vote_frames([s], spec)
    assert f.shape == (4, 2, ROI, ROI)
    for j in range(4):
        want = np.zeros((2, ROI, ROI), np.float32)
        want[1, 0, j] = 1.0  # ON counts, scaled by the largest: only the middle window's pixel
        np.testing.assert_array_equal(f[j], want)
    # without frame_us each frame is the whole quarter: both pixels, the outer one with 3x the events
    whole = vote_frames([s], {"roi_size": ROI, "params": {"frames": 4, "frame": "histogram"}})
    assert np.count_nonzero(whole[2]) == 2 and whole[2][1, 5, 2] == 1.0
    np.testing.assert_allclose(whole[2][1, 0, 2], 50 / 150)


def test_spike_frames_take_the_frame_representation_parameters():
    s = _timed_sample()
    f = vote_frames([s], {"roi_size": ROI, "params": {"frames": 4, "frame": "spikes", "frame_us": 500, "bins": 5,
                                                      "pool": 2}})
    assert f.shape == (4, 5, 8, 8)
    # 50 events in each 500 µs window, one per 10 µs: every bin of 100 µs has a spike at pooled pixel (0, j // 2)
    for j in range(4):
        assert f[j][:, 0, j // 2].tolist() == [1.0] * 5 and f[j].sum() == 5


def test_defaults_are_unchanged_and_the_options_add_votes():
    cnn, snn = get_method("cnn_recency"), get_method("snn_surrogate")
    assert cnn.spec(TrainOptions("cnn_recency"), 60)["params"] == {"frames": 4}
    default = snn.spec(TrainOptions("snn_surrogate"), 60)
    assert default["window"]["kind"] == "cbw" and methods.votes(default) == 0
    voted = snn.spec(TrainOptions("snn_surrogate", repr_params={"frames": 8}), 60)
    assert voted["window"] == {"kind": "full"}
    assert voted["params"] == {"frame": "spikes", "frame_us": 2500, "bins": 12, "pool": 2, "frames": 8}
    rows = {r.key: r for r in TABLES["table2"]}
    assert rows["cnn_windows"].method == "cnn_recency" and rows["snn_surrogate_votes"].method == "snn_surrogate"


@pytest.mark.parametrize(
    ("method", "params", "shape"),
    [
        ("cnn_recency", {"frames": 3, "frame": "histogram", "frame_us": 5000}, [2, ROI, ROI]),
        ("snn_surrogate", {"frames": 3}, [12, ROI // 2, ROI // 2]),
    ],
)
def test_a_voting_model_averages_its_frames_probabilities_and_reloads(tiny_dataset, tmp_path, method, params, shape):
    import torch

    opts = TrainOptions(method, epochs=2, batch_size=8, lr=3e-3, seed=1, repr_params=params, window_length_us=5000)
    clf, report = train(tiny_dataset, opts, out=tmp_path / "m.safetensors")
    assert clf.input_spec["shape"] == shape and report["test"]["samples"] == 8
    samples = list(ObjectDataset(tiny_dataset).subset(np.arange(5)))
    frames = vote_frames(samples, clf.input_spec)
    assert frames.shape == (15, *shape)
    with torch.no_grad():
        p = torch.softmax(clf.net(torch.from_numpy(frames)).double(), 1).numpy()
    want = p.reshape(5, 3, -1).mean(axis=1)
    np.testing.assert_allclose(clf.predict_scores(samples), want, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(load_model(tmp_path / "m.safetensors").predict_scores(samples), want, rtol=1e-4,
                               atol=1e-5)
