"""Known-answer streams for the crowded-belt settings: discs that enter the view together stay two objects."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.app.bench.tracking_cli import SCENE_TRACKERS
from evsort.inspection.events import RecordingChunk
from evsort.inspection.packets import packetize
from evsort.inspection.stages import StreamContext
from evsort.plugins.tracking.meanshift import MeanShiftTracker

V = 4.4 / 1000  # px per µs: the conveyor belt


def _track(ev, chunk_events=50_000):
    tr = MeanShiftTracker(**SCENE_TRACKERS["crowded"]["tracker"])
    tr.setup(StreamContext(346, 260))
    out = []
    reads = (RecordingChunk(ev[i : i + chunk_events]) for i in range(0, len(ev), chunk_events))
    for p in packetize(reads, span_us=500):
        out += tr.process(p)
    return out + tr.finish()


def _errors(objs, paths):
    """Per path: the mean centre error over its fully-visible span of the object that follows it (distinct ones)."""
    got = []
    for _, _, f in paths:
        best = (np.inf, None)
        for o in objs:
            trk = np.asarray(o.track)
            a, b = o.fully_visible_us
            sel = (trk[:, 0] >= a) & (trk[:, 0] <= b)
            tx, ty = f(trk[sel, 0])
            err = float(np.hypot(trk[sel, 1] - tx, trk[sel, 2] - ty).mean())
            best = min(best, (err, o.object_id), key=lambda e: e[0])
        got.append(best)
    return got


PAIRS = {
    # two r = 30 discs one behind the other along the belt, their outlines 2 px apart: the front disc's box
    # held the back disc's leading arc (errors 2.7 and 4.3 px before the side rule)
    "in a row": (30.0, [(-40.0, 130.0), (-102.0, 130.0)], 2.0),
    # two r = 25 discs entering together, offset along and across the belt (2.6 px before)
    "diagonal": (25.0, [(-40.0, 110.0), (-80.0, 150.0)], 1.5),
}


@pytest.mark.parametrize("name", PAIRS)
def test_two_discs_entering_together_are_two_objects_at_their_centres(name, disc_stream):
    radius, starts, limit = PAIRS[name]
    paths = [(0, 100_000, lambda t, x0=x0, y0=y0: (x0 + V * t, y0 + 0 * t)) for x0, y0 in starts]
    objs = _track(disc_stream(paths, radius=radius, rate_per_ms=1200))
    errs = _errors(objs, paths)
    assert len(objs) == 2 and len({e[1] for e in errs}) == 2
    assert max(e[0] for e in errs) <= limit


def test_the_crowded_settings_do_not_depend_on_how_the_stream_is_read(disc_stream):
    starts = PAIRS["in a row"][1]
    paths = [(0, 100_000, lambda t, x0=x0, y0=y0: (x0 + V * t, y0 + 0 * t)) for x0, y0 in starts]
    ev = disc_stream(paths, radius=30.0, rate_per_ms=1200)
    a = _track(ev, 50_000)
    b = _track(ev, 7_777)
    assert [o.object_id for o in a] == [o.object_id for o in b]
    for oa, ob in zip(a, b):
        assert np.array_equal(np.asarray(oa.track), np.asarray(ob.track))
        assert oa.fully_visible_us == ob.fully_visible_us
