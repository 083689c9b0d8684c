"""Known-answer tests of turning a track into an object sample (plugins/tracking/samples.py)."""

import numpy as np
import pytest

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


def _placed_reference(t, x, y, p, tt, cx, cy, roi):
    """The ROI placement by its definition, event by event in numpy (events in time order).

    Each event's node interval ``j`` (the first whose end is not before it, the
    last for later events), its corner ``ceil(cx[j] + (t - tt[j])·vx - roi/2 - eps)``
    with the time held at the track's ends, kept when inside the ROI.
    """
    m = tt.size
    half = roi / 2.0 + TB.CORNER_EPS
    tc = np.clip(t.astype(np.float64), tt[0], tt[-1])
    j = np.searchsorted(tt[1 : m - 1], tc, side="left") if m > 2 else np.zeros(t.size, np.int64)
    if m > 1:
        d = tt[j + 1] - tt[j]
        with np.errstate(divide="ignore", invalid="ignore"):
            vx = np.where(d > 0, (cx[j + 1] - cx[j]) / d, 0.0)
            vy = np.where(d > 0, (cy[j + 1] - cy[j]) / d, 0.0)
    else:
        vx = vy = np.zeros(t.size)
    left = np.ceil(cx[j] + (tc - tt[j]) * vx - half).astype(np.int64)
    top = np.ceil(cy[j] + (tc - tt[j]) * vy - half).astype(np.int64)
    u, v = x.astype(np.int64) - left, y.astype(np.int64) - top
    inside = (u >= 0) & (u < roi) & (v >= 0) & (v < roi)
    return t[inside], u[inside].astype(np.uint16), v[inside].astype(np.uint16), p[inside]


def _random_track_and_events(rng, m, n, roi):
    """A wandering track of ``m`` nodes and ``n`` events near it (some outside the ROI, some before/after it)."""
    tt = np.cumsum(rng.uniform(50, 900, m)) + rng.uniform(0, 1e5)
    cx = np.cumsum(rng.normal(0, rng.uniform(0.1, 8), m)) + rng.uniform(40, 300)
    cy = np.cumsum(rng.normal(0, rng.uniform(0.1, 8), m)) + rng.uniform(40, 200)
    lo, hi = tt[0] - 2000, tt[-1] + 2000
    t = np.sort(rng.integers(int(lo), int(hi), n))
    if n > 10:
        t[n // 3 : n // 3 + 10] = t[n // 3]  # a burst of equal times
    x = np.interp(t, tt, cx) + rng.normal(0, roi / 2.5, n)
    y = np.interp(t, tt, cy) + rng.normal(0, roi / 2.5, n)
    x, y = np.clip(np.round(x), 0, 600).astype(np.uint16), np.clip(np.round(y), 0, 600).astype(np.uint16)
    return tt, cx, cy, t.astype(np.int64), x, y, rng.choice(np.array([-1, 1], np.int8), n)


def test_place_in_roi_equals_its_definition_event_by_event():
    rng = np.random.default_rng(11)
    for trial in range(300):
        roi = int(rng.choice([10, 31, 60, 90]))
        m = int(rng.choice([1, 2, 3, int(rng.integers(4, 120))]))
        n = int(rng.integers(1, 5000))
        tt, cx, cy, t, x, y, p = _random_track_and_events(rng, m, n, roi)
        # the events as time-ordered segments of a longer log with other events between them
        cuts = np.sort(rng.choice(np.arange(1, n), size=min(n - 1, int(rng.integers(0, 6))), replace=False))
        pieces = np.split(np.arange(n), cuts)
        gap = 7
        starts = np.array([piece[0] + gap * (k + 1) for k, piece in enumerate(pieces) if piece.size], np.int64)
        counts = np.array([piece.size for piece in pieces if piece.size], np.int64)
        size = n + gap * (len(pieces) + 1)
        lt, lx, ly = np.full(size, -1, np.int64), np.zeros(size, np.uint16), np.zeros(size, np.uint16)
        lp = np.zeros(size, np.int8)
        for s, c, piece in zip(starts, counts, [q for q in pieces if q.size]):
            lt[s : s + c], lx[s : s + c], ly[s : s + c], lp[s : s + c] = t[piece], x[piece], y[piece], p[piece]
        got = S.place_in_roi(lt, lx, ly, lp, starts, counts, tt, cx, cy, roi)
        want = _placed_reference(t, x, y, p, tt, cx, cy, roi)
        for g, w in zip(got, want):
            assert g.dtype == w.dtype and np.array_equal(g, w), (trial, m, n, roi)


def _nodes_reference(ts, states):
    """The kept nodes and the per-ms track by their definition (numpy)."""
    keep = np.concatenate([[True], np.diff(ts) > 0])
    ts, states = ts[keep], states[keep]
    t0, t1 = int(np.ceil(ts[0])), int(np.floor(ts[-1]))
    grid = np.arange(t0, t1 + 1, 1000, dtype=np.int64)
    if grid.size == 0 or grid[-1] < t1:
        grid = np.append(grid, t1)
    grid = grid.astype(np.float64)
    cols = [grid] + [np.interp(grid, ts, states[:, a, k]) for a, k in ((0, 0), (1, 0), (0, 1), (1, 1))]
    return ts, states[:, 0, 0], states[:, 1, 0], np.stack(cols, axis=1)


def test_track_nodes_equal_numpy_interp_bit_for_bit():
    rng = np.random.default_rng(3)
    for trial in range(300):
        n = int(rng.choice([1, 2, int(rng.integers(3, 300))]))
        step = rng.uniform(0.1, 900, n) if trial % 3 else rng.choice([0.0, 0.4, 500.0, 1000.0], n)
        ts = np.cumsum(step) + rng.uniform(0, 1e6) * (trial % 2)
        if trial % 5 == 0 and n > 3:
            ts[n // 2] = ts[n // 2 - 1] - 1.0  # a step back in time is dropped as a repeat is
        states = rng.normal(0, 50, (n, 2, 3))
        got = S.track_nodes(ts, states)
        for g, w in zip(got, _nodes_reference(ts, states)):
            assert np.array_equal(g, w), trial
    # one node on a fraction of a µs: the grid is that node's floor, before it, holding its value
    tt, cx, cy, track = S.track_nodes(np.array([12.5]), np.array([[[3.0, 1.0, 0.0], [4.0, 2.0, 0.0]]]))
    assert track.tolist() == [[12.0, 3.0, 4.0, 1.0, 2.0]]


def test_frames_are_cropped_to_the_roi_at_their_time():
    tt, cx, cy = np.array([0.0, 1000.0]), np.array([10.0, 30.0]), np.array([5.0, 5.0])
    img = np.arange(20 * 40, dtype=np.uint16).reshape(20, 40)
    frames = [(-1, img), (500, img), (1000, img), (1001, img)]  # the first and last lie outside the track
    out = S.crop_frames(frames, tt, cx, cy, 6)
    # centre x 20 at 500 µs: columns 17..22; y 5: rows 2..7 ; at 1000 µs columns 27..32
    assert out.t.tolist() == [500, 1000]
    assert np.array_equal(out.images[0], img[2:8, 17:23]) and np.array_equal(out.images[1], img[2:8, 27:33])
    # near the corner of the sensor the crop is padded with zeros
    # (centre (1, 18.5): columns -2..3, rows 16..21 of a 40 x 20 image)
    edge = S.crop_frames([(0, img)], np.array([0.0]), np.array([1.0]), np.array([18.5]), 6)
    want = np.zeros((6, 6), np.uint16)
    want[:4, 2:] = img[16:20, :4]
    assert np.array_equal(edge.images[0], want)
    assert S.crop_frames([(5, img)], tt + 10, cx, cy, 6) is None and S.crop_frames([], tt, cx, cy, 6) is None


@pytest.mark.parametrize("scene", ["freefall", "conveyor"])
def test_demo_samples_hold_their_events_and_frames_as_defined(scene, monkeypatch):
    """On the bundled demo recordings every hand-off sample's events and frame crops equal their definitions (the
    smoothed placement; the presets' lagged one: tests/plugins/tracking/test_lagged.py)."""
    from evsort.datasets import demo
    from evsort.inspection.batch import prepare_pipeline
    from evsort.inspection.io import open_recording
    from evsort.inspection.runner import Runner
    from evsort.plugins.tracking import meanshift

    placed, cropped = [], []
    crop_frames = S.crop_frames

    def roi_events(hist, rows, lt, lx, ly, lp, tt, cx, cy, roi):
        got = S.roi_events_from_log(hist, rows, lt, lx, ly, lp, tt, cx, cy, roi)
        off, cnt = hist[rows, TB.H_OFF].astype(np.int64), hist[rows, TB.H_CNT].astype(np.int64)
        sel = np.concatenate([np.arange(a, a + c) for a, c in zip(off, cnt)])
        placed.append((got, _placed_reference(lt[sel], lx[sel], ly[sel], lp[sel], tt, cx, cy, roi)))
        return got

    def crop(frames, tt, cx, cy, roi):
        got = crop_frames(frames, tt, cx, cy, roi)
        want = []
        for t, img in frames:  # the definition: np.interp of the centre, roi_corner, zero padding
            if tt[0] <= t <= tt[-1]:
                left, top = int(S.roi_corner(np.interp(t, tt, cx), roi)), int(S.roi_corner(np.interp(t, tt, cy), roi))
                padded = np.zeros((img.shape[0] + 2 * roi, img.shape[1] + 2 * roi), img.dtype)
                padded[roi:-roi, roi:-roi] = img
                want.append((t, padded[top + roi : top + 2 * roi, left + roi : left + 2 * roi]))
        cropped.append((got, want))
        return got

    monkeypatch.setattr(meanshift, "roi_events_from_log", roi_events)
    monkeypatch.setattr(S, "crop_frames", crop)
    pipe = prepare_pipeline(scene, ["meanshift.placement=smoothed"], demo.model_path(scene))
    with open_recording(demo.path(scene)) as r:
        Runner(pipe).run_all(r)
    assert len(placed) >= 5 and len(cropped) == len(placed)
    for got, want in placed:
        assert len(got[0]) > 10_000
        assert all(g.dtype == w.dtype and np.array_equal(g, w) for g, w in zip(got, want))
    assert sum(len(w) for _, w in cropped) >= len(cropped)  # the demo recordings have frames
    for got, want in cropped:
        assert got.t.tolist() == [t for t, _ in want]
        assert all(np.array_equal(g, w) for g, (_, w) in zip(got.images, want))
