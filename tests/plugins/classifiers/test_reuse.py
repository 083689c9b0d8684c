"""The classifier stage takes the window and representation that earlier stages wrote when they match its model."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from evsort.datasets.classify import train
from evsort.inspection.registry import registry
from evsort.inspection.stages import StreamContext
from evsort.plugins.classifiers import inputs
from evsort.plugins.classifiers.training import TrainOptions

from .conftest import CLASSES, make_object


@pytest.fixture(scope="module")
def models(tiny_dataset, tmp_path_factory):
    d = tmp_path_factory.mktemp("reuse")
    out = {}
    for name, kw in {"hats": {}, "histogram": {"representation": "histogram"}}.items():
        path = d / f"{name}.safetensors"
        train(tiny_dataset, TrainOptions("hats_svm", window_length_us=5000, seed=1, **kw), out=path)
        out[name] = path
    return out


def _samples(n=12, seed=3):
    rng = np.random.default_rng(seed)
    return [make_object(rng, i, CLASSES[i % 2]) for i in range(n)]


def _stage(name, **config):
    stage = registry.get(name)(config)
    stage.setup(StreamContext(64, 64))
    return stage


def _decisions(model, samples):
    clf = _stage("hats_svm", model=str(model))
    return [(d.label, d.scores) for d in (clf.process(s) for s in samples)]


def _forbid(monkeypatch, *names):
    """Make the classifier's own window / representation functions fail, so only reuse can succeed."""
    import evsort.plugins.representations as R
    import evsort.plugins.windows as W

    def fail(*a, **k):
        raise AssertionError("computed again instead of reused")

    for name in names:
        monkeypatch.setattr(W if name == "cbw" else R, name, fail)


@pytest.mark.parametrize("representation", ["hats", "histogram"])
def test_matching_window_and_representation_are_reused_with_the_same_decisions(models, monkeypatch, representation):
    samples = _samples()
    fresh = _decisions(models[representation], copy.deepcopy(samples))
    window, rep = _stage("cbw", window_us=5000), _stage(representation)
    staged = [rep.process(window.process(s)) for s in samples]
    _forbid(monkeypatch, "cbw", representation)
    assert _decisions(models[representation], staged) == fresh


def test_a_matching_window_alone_is_reused(models, monkeypatch):
    samples = _samples()
    fresh = _decisions(models["hats"], copy.deepcopy(samples))
    window, rep = _stage("cbw", window_us=5000), _stage("hats", tau_us=500.0)  # another τ: HATS computed again
    staged = [rep.process(window.process(s)) for s in samples]
    assert all(inputs.representation_from_stage(s, _spec(models["hats"])) is None for s in staged)
    _forbid(monkeypatch, "cbw")
    assert _decisions(models["hats"], staged) == fresh


def _spec(model):
    from evsort.inspection.models import load_model

    return load_model(model).input_spec


@pytest.mark.parametrize("window_config", [{"window_us": 4000}, {"window_us": 5000, "step_us": 100},
                                           {"window_us": 5000, "rho": 2}])
def test_another_window_is_not_reused_and_the_model_gets_its_own(models, window_config):
    samples = _samples()
    fresh = _decisions(models["hats"], copy.deepcopy(samples))
    window, rep = _stage("cbw", **window_config), _stage("hats")
    staged = [rep.process(window.process(s)) for s in samples]
    spec = _spec(models["hats"])
    assert all(inputs.window_from_stage(s, spec["window"]) is None for s in staged)
    # the stage's HATS is still taken where the other search happened to land on the model's own window
    own = [inputs.window_span(s, spec["window"]) for s in staged]
    reused = [inputs.representation_from_stage(s, spec) is not None for s in staged]
    assert reused == [s.window_us == w for s, w in zip(staged, own)]
    assert _decisions(models["hats"], staged) == fresh


def test_a_window_changed_after_its_stage_or_a_random_stage_window_is_not_reused(models):
    spec = _spec(models["hats"])
    s = _stage("hats").process(_stage("cbw", window_us=5000).process(_samples(1)[0]))
    assert inputs.window_from_stage(s, spec["window"]) == s.window_us
    assert inputs.representation_from_stage(s, spec) is not None
    chosen = s.window_us
    s.window_us = (chosen[0] + 1, chosen[1] + 1)  # set by hand after the stages
    assert inputs.window_from_stage(s, spec["window"]) is None
    # the model searches its own window again; the HATS recorded on that same window is still the right one
    assert inputs.window_span(s, spec["window"]) == chosen
    np.testing.assert_array_equal(inputs.representation_from_stage(s, spec),
                                  inputs.represent(s.events.time_slice(*chosen), s, spec))
    s.features["made_by"]["hats"]["window_us"] = s.window_us  # a HATS of another window is not taken
    assert inputs.representation_from_stage(s, spec) is None
    r = _stage("random_window", window_us=5000).process(_samples(1)[0])
    assert inputs.window_from_stage(r, {"kind": "random", "length_us": 5000, "seed": 0}) is None
    f = _stage("full_window").process(_samples(1)[0])
    assert inputs.window_from_stage(f, {"kind": "full"}) == f.window_us
