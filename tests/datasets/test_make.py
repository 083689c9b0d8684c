"""Building a data set: class balance, top-up rounds, determinism; end to end with the simulator."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evsort.datasets import make
from evsort.datasets.make import SCENES, BatchJob, batch_seed, build_dataset
from evsort.datasets.objects_h5 import ObjectDataset
from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events
from evsort.inspection.objects import ObjectSample


def _fake_runner(drop: float = 0.0, bias: str | None = None):
    """Stands in for the simulator: one sample per asked label, some lost, some of the wrong class."""
    calls = []

    def run(job: BatchJob):
        calls.append(job)
        rng = np.random.default_rng(job.seed)
        out = []
        for k, label in enumerate(job.labels):
            if rng.random() < drop:
                continue  # e.g. an object that left no events
            if bias is not None and rng.random() < 0.3:
                label = bias  # a scene that cannot be told which label to draw
            n = int(rng.integers(1, 50))
            ev = Events(
                np.sort(rng.integers(0, 1000, n)),
                rng.integers(0, job.roi_size, n),
                rng.integers(0, job.roi_size, n),
                np.ones(n, np.int8),
                job.roi_size,
                job.roi_size,
            )
            out.append(
                ObjectSample(
                    k,
                    job.roi_size,
                    ev,
                    0,
                    1000,
                    np.zeros((2, 5)),
                    label=label,
                    source=f"fake:{job.seed}",
                    sensor_size=(job.width, job.height),
                )
            )
        return out

    run.calls = calls
    return run


def test_every_class_gets_exactly_its_count(tmp_path):
    runner = _fake_runner(drop=0.25, bias="rings_3")
    rep = build_dataset("balls", tmp_path / "b.h5", per_class=23, seed=5, batch_objects=10, runner=runner)
    ds = ObjectDataset(tmp_path / "b.h5")
    assert ds.class_counts() == {f"rings_{k}": 23 for k in range(4)} == rep.class_counts
    assert ds.roi_size == 60 and ds.class_names == list(SCENES["balls"].class_names)
    assert max(j.round for j in runner.calls) >= 1  # losses were topped up
    assert rep.dropped.get("rings_3", 0) > 0  # the surplus of the biased class was dropped
    assert ds.generator["seed"] == 5 and ds.generator["class_counts"] == {f"rings_{k}": 23 for k in range(4)}
    # batches: derived seeds, no more than batch_objects objects
    assert all(len(j.labels) <= 10 for j in runner.calls)
    assert len([j for j in runner.calls if j.round == 0]) == 10  # 92 objects in batches of at most 10
    assert len({j.seed for j in runner.calls}) == len(runner.calls)
    assert runner.calls[0].seed == batch_seed(5, 0, 0)


def test_same_seed_same_file_other_seed_other_file(tmp_path):
    def content(path):
        ds = ObjectDataset(path)
        return [(s.label, s.source, s.events.t.tobytes()) for s in ds]

    build_dataset("beans", tmp_path / "a.h5", per_class=7, seed=1, batch_objects=4, runner=_fake_runner(0.3))
    build_dataset("beans", tmp_path / "b.h5", per_class=7, seed=1, batch_objects=4, runner=_fake_runner(0.3))
    build_dataset("beans", tmp_path / "c.h5", per_class=7, seed=2, batch_objects=4, runner=_fake_runner(0.3))
    assert content(tmp_path / "a.h5") == content(tmp_path / "b.h5")
    assert content(tmp_path / "a.h5") != content(tmp_path / "c.h5")
    assert ObjectDataset(tmp_path / "a.h5").roi_size == 90


def test_paper_sizes_are_the_default():
    assert dict(zip(SCENES["balls"].class_names, SCENES["balls"].paper_counts)) == {
        f"rings_{k}": 2000 for k in range(4)
    }
    assert dict(zip(SCENES["beans"].class_names, SCENES["beans"].paper_counts)) == {"white": 9353, "borlotti": 9451}
    assert (SCENES["balls"].roi_size, SCENES["beans"].roi_size) == (60, 90)


def test_a_scene_that_never_gives_a_class_is_reported(tmp_path, monkeypatch):
    monkeypatch.setattr(make, "MAX_ROUNDS", 3)

    def never_borlotti(job):
        return [s for s in _fake_runner()(job) if s.label != "borlotti"]

    with pytest.raises(ConfigError, match="still missing"):
        build_dataset("beans", tmp_path / "x.h5", per_class=3, runner=never_borlotti)
    assert ObjectDataset(tmp_path / "x.h5").class_counts() == {"white": 3, "borlotti": 0}


@pytest.mark.parametrize(
    "scene,params",
    [("balls", []), pytest.param("beans", ["--param", "noise_hz=0.1", "-p", "frame_gain=200"], marks=pytest.mark.slow)],
)
def test_dataset_make_end_to_end(tmp_path, scene, params, capsys):
    from evsort.app.cli.main import main

    out = tmp_path / f"{scene}.h5"
    assert (
        main(["dataset", "make", "--scene", scene, "--per-class", "3", "--seed", "4", "--out", str(out), "-q", *params])
        == 0
    )
    ds = ObjectDataset(out)
    spec = SCENES[scene]
    assert ds.class_counts() == {c: 3 for c in spec.class_names}
    assert ds.generator["simulate_params"] == ({"noise_hz": 0.1, "frame_gain": 200.0} if params else {})
    assert all(s.frames is not None and len(s.frames) >= 1 for s in ds)
    assert ds.roi_size == spec.roi_size and ds.sensor_size == spec.sensor_size
    for s in ds:
        assert s.n_events > 0 and s.events.sensor_size == (spec.roi_size, spec.roi_size)
        assert s.source.startswith(f"synthetic:{spec.simulator_scene}:seed=")
        assert s.track.shape[1] == 5 and np.all(np.diff(s.events.t) >= 0)
        # motion-compensated: the object's events sit around the ROI centre
        cx, cy = s.events.x.mean(), s.events.y.mean()
        assert abs(cx - spec.roi_size / 2) < spec.roi_size / 4 and abs(cy - spec.roi_size / 2) < spec.roi_size / 4
    assert main(["dataset", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["samples"] == 3 * len(spec.class_names) and info["generator"]["scene"] == scene


def test_bad_simulator_parameters_fail_before_simulating(tmp_path, capsys):
    from evsort.app.cli.main import main

    assert (
        main(
            [
                "dataset",
                "make",
                "--scene",
                "balls",
                "--per-class",
                "1",
                "--out",
                str(tmp_path / "x.h5"),
                "--param",
                "no_such=1",
            ]
        )
        == 2
    )
    assert "no_such" in capsys.readouterr().err
    assert (
        main(
            [
                "dataset",
                "make",
                "--scene",
                "balls",
                "--per-class",
                "1",
                "--out",
                str(tmp_path / "x.h5"),
                "--param",
                "labels=rings_0",
            ]
        )
        == 2
    )
    assert "set by the data-set builder" in capsys.readouterr().err


@pytest.mark.slow
def test_two_jobs_give_the_same_file_as_one(tmp_path):

    def content(path):
        return [
            (s.label, s.source, s.object_id, s.events.t.tobytes(), s.events.x.tobytes()) for s in ObjectDataset(path)
        ]

    a = build_dataset("balls", tmp_path / "one.h5", per_class=1, seed=8, batch_objects=2, jobs=1)
    b = build_dataset("balls", tmp_path / "two.h5", per_class=1, seed=8, batch_objects=2, jobs=2)
    assert a.batches == b.batches == 4  # MIN_BATCHES, whatever the workers
    assert content(tmp_path / "one.h5") == content(tmp_path / "two.h5")
