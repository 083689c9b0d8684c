"""The sorter behind the tracker on the bundled demo recordings, scored against their ground truth.

The ``truth_label`` classifier stands in for a model, so the score measures the
sorter alone: with perfect labels every object must land in its bin, and the
predicted crossing of a line 100 px past the view must be within 0.5 ms of the
true crossing.
"""

import pytest
from evsort.datasets import demo
from evsort.inspection.io import open_recording
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.results import decision_row
from evsort.inspection.runner import Runner
from evsort.inspection.sorting_sim import SortingSimulator, load_truth

SCENES = ("conveyor", "freefall")


def test_presets_eject_100_px_past_the_view_in_the_direction_of_motion():
    conveyor = Pipeline.load("conveyor").step("eject")
    freefall = Pipeline.load("freefall").step("eject")
    assert not conveyor.enabled and not freefall.enabled  # switched on where a classifier runs
    assert conveyor.config.line == ((446.0, 0.0), (446.0, 260.0))  # right edge (346) + 100, across the belt
    assert freefall.config.line == ((0.0, 360.0), (346.0, 360.0))  # bottom edge (260) + 100
    assert (conveyor.config.motion, freefall.config.motion) == ("cv", "ca")


@pytest.fixture(scope="module", params=SCENES)
def scene_run(request):
    scene = request.param
    pipe = Pipeline.load(scene)
    pipe.insert(pipe.index("eject"), "truth_label", {"truth": str(demo.truth_path(scene))})
    pipe.enable("eject")
    rows = []
    with open_recording(demo.path(scene)) as reader:
        for res in Runner(pipe).run(reader):
            rows += [decision_row(d, scene) for d in res.decisions]
    truth = load_truth(demo.truth_path(scene))
    return scene, pipe, rows, SortingSimulator.from_sorter_config(truth, pipe.step("eject").stage.config)


def test_perfect_labels_sort_every_object_into_its_bin(scene_run):
    scene, pipe, rows, sim = scene_run
    score = sim.score(rows)
    assert score.matched == score.truth_objects == len(rows)
    assert score.correct == score.truth_objects
    assert score.wrongly_ejected == score.missed == score.late == 0
    assert all(c["yield"] == 1.0 for c in score.per_class.values() if c["objects"])
    assert set(score.bin_purity.values()) == {1.0}


def test_eject_time_within_half_a_millisecond_of_the_true_crossing(scene_run):
    scene, pipe, rows, sim = scene_run
    err = sim.score(rows).eject_time_error_us
    assert err["n"] == len(rows)
    assert err["abs_max"] < 500.0


def test_rows_carry_the_valve_command_and_both_latencies(scene_run):
    _, _, rows, _ = scene_run
    for r in rows:
        assert r["decision"] in ("eject", "pass")
        assert r["stream_latency_us"] >= 0 and r["processing_latency_us"] > 0
        assert r["t_decision_us"] == r["window_end_us"] + r["stream_latency_us"]
        if r["decision"] == "eject":
            assert r["eject_t_us"] == pytest.approx(r["cross_t_us"] - 2000, abs=1)
            assert r["nozzle"] is not None
        else:
            assert r["eject_t_us"] is None
