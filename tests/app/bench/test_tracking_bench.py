"""The tracking bench's per-object failure columns, on a hand-made score with known answers."""

from __future__ import annotations

import numpy as np

from evsort.app.bench.tracking_cli import failures
from evsort.inspection.track_eval import score_tracking


def _truth_obj(i, t0, x0, y0, vx):
    t = np.arange(t0, t0 + 50_000, 1000)
    tr = [[int(tt), x0 + vx * (tt - t0) / 1000, y0] for tt in t]
    return {"id": i, "track": tr, "t_fully_visible_us": [t0 + 10_000, t0 + 40_000]}


def _tracked(oid, obj, dx):
    tr = np.array(obj["track"], dtype=np.float64)
    rows = np.stack([tr[:, 0], tr[:, 1] + dx, tr[:, 2], np.zeros(len(tr)), np.zeros(len(tr))], axis=1)

    class T:
        object_id = oid
        track = rows
        fully_visible_us = tuple(obj["t_fully_visible_us"])

    return T()


def test_failures_name_missed_truth_false_objects_and_the_worst_matches():
    objs = [_truth_obj(0, 0, 10, 50, 2.0), _truth_obj(1, 20_000, 200, 80, -2.0), _truth_obj(2, 100_000, 30, 30, 1.0)]
    truth = {"objects": objs}
    tracked = [_tracked(5, objs[0], 1.0), _tracked(6, objs[1], 3.0), _tracked(7, objs[0], 40.0)]
    got = failures(score_tracking(tracked, truth), truth, [t.object_id for t in tracked])
    assert got == {"missed_truth_ids": [2], "false_object_ids": [7], "over_1.5px": [[1, 3.0]]}
