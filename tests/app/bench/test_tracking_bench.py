"""The tracking bench's per-object failure columns, on a hand-made score with known answers."""

from __future__ import annotations

import numpy as np
import pytest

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


def _two_disc_packets():
    """500 µs packets of two r = 20 disc rims crossing a 346 × 260 sensor left to right at 4 px/ms (2 objects)."""
    from evsort.inspection.events import Events, RecordingChunk
    from evsort.inspection.packets import packetize

    rng = np.random.default_rng(3)
    parts = []
    for t0, y0 in ((0, 80.0), (10_000, 180.0)):
        t = np.sort(rng.uniform(t0, t0 + 100_000, 60_000))
        ang = rng.uniform(0, 2 * np.pi, t.size)
        x = -30 + 4.0 * (t - t0) / 1000 + 20 * np.cos(ang)
        y = y0 + 20 * np.sin(ang)
        parts.append((t, x, y, np.where(np.cos(ang) > 0, 1, -1)))
    t, x, y, p = (np.concatenate(c) for c in zip(*parts))
    keep = (x >= 0) & (x < 346)
    o = np.argsort(t[keep], kind="stable")
    ev = Events(
        t[keep][o].astype(np.int64), x[keep][o].astype(np.uint16), y[keep][o].astype(np.uint16), p[keep][o], 346, 260
    )
    return list(packetize([RecordingChunk(ev)], span_us=500))


def test_track_packets_times_one_sample_build_per_object():
    from evsort.app.bench.tracking_cli import track_packets

    packets = _two_disc_packets()
    build_cpu: list[float] = []
    out, wall, cpu = track_packets("freefall", packets, {"sensor": [346, 260]}, {"motion_model": "cv"}, build_cpu)
    assert len(out) == 2
    assert len(build_cpu) == 2 and all(c >= 0 for c in build_cpu)
    assert sum(build_cpu) <= cpu


def test_dv_peer_runs_on_the_same_packets():
    pytest.importorskip("dv_processing")
    from evsort.app.bench.tracking_cli import dv_peer

    packets = _two_disc_packets()
    wall, cpu = dv_peer(packets[:60], (346, 260), 30, 1)
    assert wall > 0 and cpu >= 0
