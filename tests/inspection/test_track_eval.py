"""Scoring tracked objects against ground truth, one object at a time."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection import track_eval
from evsort.inspection.object_record import ObjectRecord
from evsort.inspection.track_eval import TrackingScorer, match_to_truth, score_tracking


def _truth_obj(i, t0, x0, y0, vx):
    t = np.arange(t0, t0 + 50_000, 1000)
    tr = [[int(tt), x0 + vx * (tt - t0) / 1000, y0] for tt in t]
    return {"id": i, "label": f"c{i}", "track": tr, "t_fully_visible_us": [t0 + 10_000, t0 + 40_000]}


def _tracked(oid, obj, dx, dy=0.0, fv_shift=0):
    tr = np.array(obj["track"], dtype=np.float64)
    rows = np.stack([tr[:, 0], tr[:, 1] + dx, tr[:, 2] + dy, np.zeros(len(tr)), np.zeros(len(tr))], axis=1)
    a, b = obj["t_fully_visible_us"]

    class T:  # what the scorer reads: a sample or a record
        object_id = oid
        track = rows
        fully_visible_us = (a + fv_shift, b - fv_shift)

    return T()


@pytest.fixture
def scene():
    objs = [_truth_obj(0, 0, 10, 50, 2.0), _truth_obj(1, 20_000, 200, 80, -2.0), _truth_obj(2, 100_000, 30, 30, 1.0)]
    tracked = [
        _tracked(1, objs[0], 1.0),  # follows truth 0, 1 px off
        _tracked(2, objs[1], 3.0, fv_shift=500),  # follows truth 1, 3 px off
        _tracked(3, objs[1], 0.0, 2.0, fv_shift=200),  # follows truth 1 too, 2 px off: the match
        _tracked(4, objs[0], 40.0),  # follows nothing
    ]
    return {"objects": objs}, tracked


def test_scorer_figures_have_known_answers(scene):
    truth, tracked = scene
    scorer = TrackingScorer(truth)
    for t in tracked:
        scorer.add(t)
    assert scorer.matches() == [(0, 0), (2, 1)]
    s = scorer.score()
    assert (s.truth_objects, s.found_objects, s.matched) == (3, 4, 2)
    assert s.recall == pytest.approx(2 / 3) and s.precision == pytest.approx(0.5)
    assert s.identity_switches == 1  # truth 1 followed by two tracked objects
    assert s.centre_rms_px == pytest.approx(np.sqrt((31 * 1 + 31 * 4) / 62))  # 31 rows per fully-visible span
    assert s.span_start_error_us == 200 and s.span_end_error_us == 200
    assert [p["object_id"] for p in s.per_object] == [1, 3] and s.per_object[1]["label"] == "c1"
    assert score_tracking(tracked, truth) == s


def test_sparse_assignment_matches_the_dense_one(scene, monkeypatch):
    truth, tracked = scene
    dense = score_tracking(tracked, truth)
    monkeypatch.setattr(track_eval, "DENSE_CELLS", 0)
    assert score_tracking(tracked, truth) == dense


def test_sparse_assignment_on_many_random_objects(monkeypatch):
    rng = np.random.default_rng(3)
    objs = [_truth_obj(i, int(rng.integers(0, 400_000)), float(rng.uniform(0, 300)), float(rng.uniform(0, 200)),
                       float(rng.uniform(-2, 2))) for i in range(60)]
    tracked = [_tracked(k, objs[int(rng.integers(0, 60))], float(rng.uniform(0, 9))) for k in range(80)]
    dense, _ = match_to_truth(tracked, objs)
    monkeypatch.setattr(track_eval, "DENSE_CELLS", 0)
    sparse, d = match_to_truth(tracked, objs)
    assert sparse == dense and len(dense) > 20
    assert d.shape == (80, 60) and np.isfinite(d).sum() >= 80


def test_records_score_like_their_samples_when_not_decimated():
    from evsort.inspection.events import Events
    from evsort.inspection.objects import ObjectSample

    obj = _truth_obj(0, 0, 10, 50, 2.0)
    t = _tracked(5, obj, 1.5)
    ev = Events(np.array([0], np.int64), np.zeros(1, np.uint16), np.zeros(1, np.uint16), np.ones(1, np.int8), 9, 9)
    s = ObjectSample(5, 9, ev, 0, 49_000, t.track, fully_visible_us=t.fully_visible_us)
    truth = {"objects": [obj]}
    assert score_tracking([ObjectRecord.from_sample(s)], truth) == score_tracking([s], truth)
