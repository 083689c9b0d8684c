"""Known-answer tests of turning a track into an object sample (plugins/tracking/samples.py)."""

import numpy as np

from evsort.plugins.tracking import _table as TB
from evsort.plugins.tracking import samples as S


def test_events_are_placed_in_the_roi_at_their_own_time():
    # centre moves from x=50 (t=0) to x=60 (t=1000), y stays 40; ROI side 10
    tt = np.array([0.0, 1000.0])
    cx, cy = np.array([50.0, 60.0]), np.array([40.0, 40.0])
    t = np.array([0, 500, 500, 500, 1000, 2000, 2000], np.int64)
    x = np.array([45, 55, 49, 59, 64, 64, 65], np.uint16)
    y = np.array([40, 40, 40, 35, 44, 40, 40], np.uint16)
    p = np.array([1, -1, 1, 1, -1, 1, -1], np.int8)
    whole = np.zeros(1, np.int64), np.array([len(t)], np.int64)
    ot, ox, oy, op = S.place_in_roi(t, x, y, p, *whole, tt, cx, cy, 10)
    # left column ceil(cx - 5): 45 at t=0, 50 at t=500, 55 from t=1000 on (held after the last
    # node); top row 35. x=49 at t=500 lies left of the ROI, x=65 at t=2000 right of it.
    assert ot.tolist() == [0, 500, 500, 1000, 2000]
    assert ox.tolist() == [0, 5, 9, 9, 9]
    assert oy.tolist() == [5, 5, 0, 9, 5]
    assert op.tolist() == [1, -1, 1, -1, 1]
    assert ox.dtype == np.uint16 and ot.dtype == np.int64 and op.dtype == np.int8


def test_log_segments_give_one_tracks_events_in_order():
    hist = np.zeros((3, TB.HCOL))
    hist[:, TB.H_OFF] = [4, 0, 7]
    hist[:, TB.H_CNT] = [2, 3, 1]
    lt = np.arange(10, dtype=np.int64) * 100
    lx = np.full(10, 30, np.uint16)
    ly = np.full(10, 30, np.uint16)
    lp = np.ones(10, np.int8)
    tt, c = np.array([0.0, 1000.0]), np.array([30.0, 30.0])
    ot, ox, oy, op = S.roi_events_from_log(hist, np.array([1, 0, 2]), lt, lx, ly, lp, tt, c, c, 10)
    assert ot.tolist() == [0, 100, 200, 400, 500, 700]
    assert set(ox.tolist()) == {5} and set(oy.tolist()) == {5}


def _visible_reference(tt, cx, cy, roi, width, height):
    """The fully-visible span with numpy on the 50 µs grid (the definition)."""
    fine = np.arange(tt[0], tt[-1] + 1, S.SPAN_RESOLUTION_US, dtype=np.float64)
    x, y = np.interp(fine, tt, cx), np.interp(fine, tt, cy)
    left, top = S.roi_corner(x, roi), S.roi_corner(y, roi)
    inside = (left >= 0) & (left + roi <= width) & (top >= 0) & (top + roi <= height)
    if not inside.any():
        return None
    d = np.diff(np.concatenate([[0], inside.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    k = int(np.argmax(ends - starts))
    return int(round(fine[starts[k]])), int(round(fine[ends[k]]))


def test_fully_visible_span_matches_its_definition():
    rng = np.random.default_rng(5)
    for trial in range(400):
        n = int(rng.integers(1, 200))
        tt = np.cumsum(rng.uniform(1, 900, n)) + rng.uniform(0, 1e6)
        if trial % 2:  # wanders in and out of view: several runs, the longest counts
            cx = 173 + 200 * np.sin(np.linspace(0, rng.uniform(1, 20), n))
        else:
            cx = np.cumsum(rng.normal(0, 3, n)) + rng.uniform(-50, 400)
        cy = np.cumsum(rng.normal(0, 3, n)) + rng.uniform(-50, 300)
        assert S.fully_visible_span(tt, cx, cy, 60, 346, 260) == _visible_reference(tt, cx, cy, 60, 346, 260)


def test_fully_visible_span_of_a_straight_crossing():
    # ROI 60 on a 346-wide sensor, left column ceil(x - 30): inside while 29 < x <= 316;
    # x = -30 + 4 px/ms reaches 29.2 at 14.8 ms (the first 50 µs step past 29) and 316 at 86.5 ms
    tt = np.array([0.0, 101_500.0])
    cx, cy = np.array([-30.0, -30.0 + 4 * 101.5]), np.array([100.0, 100.0])
    assert S.fully_visible_span(tt, cx, cy, 60, 346, 260) == (14_800, 86_500)
    assert S.fully_visible_span(tt, cx, cy + 500, 60, 346, 260) is None
