"""Known-answer tests of the lagged ROI placement (plugins/tracking/lagged.py) and the tracker's placement option."""

import numpy as np
import pytest

from evsort.plugins.tracking import _table as TB
from evsort.plugins.tracking import samples as S
from evsort.plugins.tracking.kalman import CentreFilter
from evsort.plugins.tracking.lagged import LaggedTrack
from evsort.plugins.windows.functional import contrast_curve, sample_span
from evsort.plugins.windows.incremental import CONTRAST_CURVE_KEY, CurveBuilder

from .test_samples import _placed_reference
from .test_table import _rts_reference

PACKET_US = 500


def _track_log(rng, model, n_packets, roi, uid=7):
    """A live track as the tracker logs it: one history row per packet (an other track's rows between), the
    packet's events near the centre in the row's log segment. Returns the history, the log columns and the
    time at which each row exists (its packet's end)."""
    t0 = float(rng.integers(0, 400))  # a birth inside its packet: the first row's time is not a packet end
    f = CentreFilter(t0, (60.0, 50.0), model=model, velocity=(2.0, 1.0))
    ends = [PACKET_US * (k + 1) for k in range(n_packets)]
    for t in ends[1:]:
        z = (60 + 2 * t / 1000 + rng.normal(0, 1), 50 + t / 1000 + 0.01 * (t / 1000) ** 2 + rng.normal(0, 1))
        f.step(float(t), z if rng.uniform() > 0.15 else None)
    rows = f._hist[: f._n]
    hist = np.zeros((2 * len(rows), TB.HCOL))
    cols = [[], [], [], []]
    n = 0
    for k, row in enumerate(rows):
        start = ends[k] - PACKET_US
        m = int(rng.integers(0, 300)) if k % 9 else 0  # some packets give the track no event
        t = np.sort(rng.integers(start, ends[k], m))
        if m > 20:
            t[5:15] = t[5]  # a burst of equal times
        cx, cy = row[2], row[5]
        x = np.clip(np.round(cx + rng.normal(0, roi / 2.5, m)), 0, 600).astype(np.uint16)
        y = np.clip(np.round(cy + rng.normal(0, roi / 2.5, m)), 0, 600).astype(np.uint16)
        for c, v in zip(cols, (t.astype(np.int64), x, y, rng.choice(np.array([-1, 1], np.int8), m))):
            c.append(v)
        for r, u in ((2 * k, 3.0), (2 * k + 1, float(uid))):  # track 3's rows interleave
            hist[r, TB.H_UID] = u
            hist[r, TB.H_T] = row[1]
            hist[r, TB.H_STATE : TB.H_STATE + 24] = row[2:26]
        hist[2 * k + 1, TB.H_OFF], hist[2 * k + 1, TB.H_CNT] = n, m
        n += m
    log = tuple(np.concatenate(c) for c in cols)
    return hist, log, ends, 2 if model == "cv" else 3, f.q


def _drive(hist, log, ends, order, q, lag_us, every, roi, curve=None, uid=7):
    """LaggedTrack through the packets, advanced every ``every`` packets; returns it, the times of its updates and
    the rows it saw at each."""
    lt = LaggedTrack(uid, roi, (346, 260), lag_us, order, q, curve)
    updates = []
    for k, t_end in enumerate(ends):
        if k % every == every - 1:
            lt.advance(hist, 2 * (k + 1), log, t_end)
            updates.append((t_end, k + 1))
    return lt, updates


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_lagged_nodes_are_a_fixed_lag_rts_and_the_events_their_placement(model):
    rng = np.random.default_rng(3 if model == "cv" else 4)
    roi = 30
    for lag_us, every in ((0, 1), (1500, 1), (3000, 4), (2200, 3), (10**6, 2)):
        hist, log, ends, order, q = _track_log(rng, model, 90, roi)
        lt, updates = _drive(hist, log, ends, order, q, lag_us, every, roi)
        rows = TB.track_rows(hist, 2 * len(ends), 7.0)
        ts, states = lt.finish(hist, rows, log)
        t_rows = hist[rows, TB.H_T]
        assert np.array_equal(ts, t_rows)
        # the definition: node k is fixed at the first update at least lag_us after it, by RTS back from the
        # newest row then; the nodes never fixed by an update are smoothed back from the last row
        fixed_at = np.full(len(rows), len(rows))
        for t_u, n_u in updates[::-1]:
            fixed_at[:n_u][t_rows[:n_u] <= t_u - lag_us] = n_u
        covs = hist[rows, TB.H_COV : TB.H_COV + 18].reshape(-1, 2, 3, 3)
        raw = hist[rows, TB.H_STATE : TB.H_STATE + 6].reshape(-1, 2, 3)
        for k in range(len(rows)):
            n_u = fixed_at[k]
            want = _rts_reference(t_rows[k:n_u], raw[k:n_u], covs[k:n_u], order, q)[0]
            assert np.allclose(states[k, :, :order], want[:, :order], rtol=1e-9, atol=1e-9), (lag_us, k)
            exact = TB.smooth_rows(hist, rows[k:n_u], order, q)[1][0]
            assert np.array_equal(states[k], exact)  # the same operations as the smoother's, bit for bit
        if lag_us >= 10**6:  # never fixed before the end: the whole-history smoother
            assert np.array_equal(states, TB.smooth_rows(hist, rows, order, q)[1])
        # the events: all of the track's placed at once with these nodes, event by event in numpy
        tt, cx, cy, _ = S.track_nodes(ts, states)
        sel = np.concatenate([np.arange(int(a), int(a + c)) for a, c in hist[rows][:, [TB.H_OFF, TB.H_CNT]]])
        want = _placed_reference(*(c[sel] for c in log), tt, cx, cy, roi)
        got = lt.placed()
        assert len(got[0]) > 1000
        assert all(g.dtype == w.dtype and np.array_equal(g, w) for g, w in zip(got, want))


def test_events_are_placed_while_the_track_lives_and_only_under_fixed_nodes():
    rng = np.random.default_rng(8)
    hist, log, ends, order, q = _track_log(rng, "ca", 60, 30)
    lt, updates = _drive(hist, log, ends, order, q, 2000, 2, 30)
    t_fixed, before = lt.nodes[0, lt.kept - 1], lt.n
    assert lt.fixed > 40 and t_fixed <= updates[-1][0] - 2000
    assert lt.placed()[0].max() <= t_fixed  # nothing placed beyond the last fixed node
    lt.finish(hist, TB.track_rows(hist, 2 * len(ends), 7.0), log)
    t = lt.placed()[0]
    # every event before the last fixed node's packet was placed while the track lived
    assert before >= np.count_nonzero(t < t_fixed - PACKET_US) > 0.8 * len(t)


def test_the_curve_built_while_the_track_lives_is_the_whole_samples_curve():
    rng = np.random.default_rng(9)
    roi = 30
    for every in (1, 3, 7):
        hist, log, ends, order, q = _track_log(rng, "cv", 120, roi)
        lt, _ = _drive(hist, log, ends, order, q, 1500, every, roi, CurveBuilder(roi, 2500, 1, 50))
        partial = lt.curve.done
        rows = TB.track_rows(hist, 2 * len(ends), 7.0)
        ts, states = lt.finish(hist, rows, log)
        tt, cx, cy, _ = S.track_nodes(ts, states)
        span = S.fully_visible_span(tt, cx, cy, roi, 346, 260)
        assert span is not None and partial > 0
        from evsort.inspection.events import Events

        ev = Events(*lt.placed(), roi, roi)
        got = lt.curve.curve(*lt.placed(), span)
        starts, want = contrast_curve(ev, span, window_us=2500, rho=1, step_us=50)
        assert got.origin_us == span[0] and np.array_equal(got.counts, want) and want.max() > 0


@pytest.mark.parametrize("scene", ["freefall", "conveyor"])
def test_demo_tracks_placed_lagged_carry_their_whole_curve(scene, monkeypatch):
    """On the bundled recordings the presets' lagged tracker's samples carry the contrast curve CBW would count over
    them, and their frames (cropped while the track lived) are the crops of all the track's frames with its lagged
    nodes; the smoothed placement's samples carry no curve."""
    from evsort.app.cli.track_cli import track_file
    from evsort.datasets import demo
    from evsort.plugins.tracking import meanshift

    frames_of, nodes_of = {}, {}
    build, build_sample = meanshift.MeanShiftTracker._build, meanshift.build_sample

    def keep_frames(self, uid, state, frames, handoff_us):
        s = build(self, uid, state, frames, handoff_us)
        frames_of[s.object_id] = list(frames)
        return s

    def keep_nodes(object_id, roi_size, sensor, ts, states, *rest):
        nodes_of[object_id] = S.track_nodes(np.ascontiguousarray(ts), np.ascontiguousarray(states))[:3]
        return build_sample(object_id, roi_size, sensor, ts, states, *rest)

    window = 2500 if scene == "freefall" else 1500  # the presets count the curve of the demo models' window
    with monkeypatch.context() as m:
        m.setattr(meanshift.MeanShiftTracker, "_build", keep_frames)
        m.setattr(meanshift, "build_sample", keep_nodes)
        lagged, _ = track_file(demo.path(scene), scene, [])
    cropped_before = 0
    for s in lagged:
        want = S.crop_frames(frames_of[s.object_id], *nodes_of[s.object_id], s.roi_size)
        assert want is not None and s.frames.t.tolist() == want.t.tolist()
        assert np.array_equal(s.frames.images, want.images)
        cropped_before += sum(t <= nodes_of[s.object_id][0][-1] - 10_000 for t in want.t)
    assert cropped_before >= len(lagged)  # frames well before the hand-off: cropped while the track lived
    smoothed, _ = track_file(demo.path(scene), scene, ["meanshift.placement=smoothed"])
    assert len(lagged) == len(smoothed) >= 5
    for s, ref in zip(lagged, smoothed):
        assert CONTRAST_CURVE_KEY not in ref.features
        curve = s.features[CONTRAST_CURVE_KEY]
        span = sample_span(s)
        _, want = contrast_curve(s.events, span, window_us=window, rho=1, step_us=50)
        assert curve.origin_us == span[0] and np.array_equal(curve.counts, want)
        assert abs(len(s.events) - len(ref.events)) < 0.01 * len(ref.events)  # the same track, placed a little apart


def test_the_demo_pipelines_decisions_are_the_same_run_after_run():
    """The lagged placement's updates follow the stream's clock (packet ends), never the wall clock: every decision
    field but the wall-clock latency is the same in two runs of the whole pipeline (bundled model included)."""
    import dataclasses

    from evsort.datasets import demo
    from evsort.inspection.batch import prepare_pipeline
    from evsort.inspection.io import open_recording
    from evsort.inspection.runner import Runner

    for scene in demo.names():
        runs = []
        for _ in range(2):
            rows = []
            with open_recording(demo.path(scene)) as r:
                for res in Runner(prepare_pipeline(scene, (), demo.model_path(scene))).run(r):
                    for d in [*res.decisions, *res.revisions]:
                        row = dataclasses.asdict(d)
                        row.pop("processing_latency_us")
                        rows.append(row)
            runs.append(repr(rows))
        assert runs[0] == runs[1] and runs[0].count("'label'") >= 6
