"""jAER-style cluster tracker on hand-made discs with known paths."""

import numpy as np

from evsort.inspection.events import RecordingChunk
from evsort.inspection.packets import packetize
from evsort.inspection.stages import StreamContext
from evsort.plugins.tracking.cluster import ClusterTracker


def run(tracker, ev):
    tracker.setup(StreamContext(ev.width, ev.height))
    out = []
    for pk in packetize([RecordingChunk(ev)], span_us=500):
        out += tracker.process(pk)
    return out + tracker.finish()


def test_cluster_tracker_follows_a_disc(disc_stream):
    v = 3.0
    path = lambda t: (-30 + v * t / 1000.0, 120 + 0 * t)
    ev = disc_stream([(0, 406 / v * 1000, path)], noise_hz=2.0, rate_per_ms=1500)
    out = run(ClusterTracker(roi_size=60, radius_px=30, mixing=0.02), ev)
    assert len(out) == 1
    s = out[0]
    a, b = s.fully_visible_us
    sel = (s.track[:, 0] > a + 5000) & (s.track[:, 0] < b - 5000)
    ex, ey = path(s.track[sel, 0])
    err = np.hypot(s.track[sel, 1] - ex, s.track[sel, 2] - ey)
    assert np.sqrt(np.mean(err**2)) < 3.0  # the mixing factor lags; it is the classic, not the precise tracker
    assert abs(s.track[sel, 3].mean() - v) < 0.3


def test_two_separate_discs_give_two_objects(disc_stream):
    pa = lambda t: (-30 + 3.0 * t / 1000.0, 60 + 0 * t)
    pb = lambda t: (-30 + 3.0 * t / 1000.0, 200 + 0 * t)
    ev = disc_stream([(0, 130_000, pa), (0, 130_000, pb)], rate_per_ms=1500, seed=2)
    out = run(ClusterTracker(roi_size=60, radius_px=30, mixing=0.02), ev)
    assert len(out) == 2
    ys = sorted(float(np.median(s.track[:, 2])) for s in out)
    assert abs(ys[0] - 60) < 3 and abs(ys[1] - 200) < 3
