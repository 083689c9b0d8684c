"""Window and representation stages: registered as entry points, configurable, same numbers as the functions."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.errors import ConfigError
from evsort.inspection.objects import ObjectSample
from evsort.inspection.registry import get_stage
from evsort.plugins import representations as R
from evsort.plugins.windows import cbw, random_window

from .conftest import random_events

WINDOWS = ("cbw", "random_window", "full_window")
REPRS = ("histogram", "time_surface", "recency", "voxel_grid", "spikes", "reconstruction", "hats", "matrixlstm_input")


def _sample(object_id=1, seed=0):
    ev = random_events(3000, width=12, height=12, span_us=20_000, seed=seed)
    return ObjectSample(object_id, 12, ev, 0, 20_000, np.zeros((0, 5)), fully_visible_us=(2000, 18_000))


def test_stages_are_registered_object_stages():
    for name in WINDOWS + REPRS:
        cls = get_stage(name)
        assert cls.kind.value == "object" and cls.name == name


def test_cbw_stage_sets_the_best_window_and_keeps_the_curve():
    s = get_stage("cbw")(window_us=1500, step_us=100).process(_sample())
    res = cbw(_sample(), window_us=1500, step_us=100)
    assert s.window_us == res.best and s.features["cbw"].contrast[0].tolist() == res.contrast[0].tolist()
    assert 2000 <= s.window_us[0] and s.window_us[1] <= 18_000
    s2 = get_stage("cbw")(keep_curve=False).process(_sample())
    assert "cbw" not in s2.features


def test_random_window_depends_on_seed_and_object_only():
    stage = get_stage("random_window")(window_us=1000, seed=3)
    a = [stage.process(_sample(object_id=k)).window_us for k in range(20)]
    b = [stage.process(_sample(object_id=k)).window_us for k in reversed(range(20))][::-1]
    assert a == b and len(set(a)) > 10
    rng = np.random.default_rng([3, 5])
    assert a[5] == random_window(_sample(), window_us=1000, seed=rng)


def test_full_window_stage():
    s = get_stage("full_window")().process(_sample())
    assert s.window_us == (2000, 18_000)


def test_representation_stages_equal_the_functions_on_the_window():
    s = get_stage("cbw")().process(_sample())
    for name in REPRS:
        get_stage(name)().process(s)
    inside = s.windowed_events()
    t1 = s.window_us[1]
    np.testing.assert_array_equal(s.features["histogram"], R.histogram(inside))
    np.testing.assert_array_equal(s.features["time_surface"], R.time_surface(inside, t_ref=t1))
    np.testing.assert_array_equal(s.features["recency"], R.recency(inside, t_ref=t1))
    np.testing.assert_array_equal(s.features["voxel_grid"], R.voxel_grid(inside, t_start=s.window_us[0], t_end=t1))
    np.testing.assert_array_equal(s.features["spikes"], R.spikes(inside, t_start=s.window_us[0], t_end=t1))
    np.testing.assert_array_equal(s.features["reconstruction"], R.reconstruction(inside, t_ref=t1))
    assert s.features["hats"].shape == (2, 12, 12)
    np.testing.assert_array_equal(s.features["hats"], R.hats_image(R.hats(inside), 12, 12, 3))
    # MatrixLSTM takes the whole fully-visible stream by default (the paper's configuration)
    seq = s.features["matrixlstm_input"]
    assert seq.features.shape[0] == len(s.events)
    np.testing.assert_array_equal(seq.features, R.matrixlstm_input(s.events, t_start=2000, t_end=18_000).features)


def test_stage_parameters_and_key():
    s = get_stage("voxel_grid")(n_bins=7, key="vox7").process(_sample())
    assert s.features["vox7"].shape == (7, 12, 12)
    s = get_stage("hats")(layout="cells", cell_size=4).process(_sample())
    assert s.features["hats"].shape == (9, 2, 3, 3)
    with pytest.raises(ConfigError, match="voxel_grid.n_bins"):
        get_stage("voxel_grid")(n_bins=0)
    with pytest.raises(ConfigError, match="hats: the surface"):
        get_stage("hats")(cell_size=2).process(_sample())
