"""Known-answer tests of the track-table kernels (plugins/tracking/_table.py) and the Kalman view on them."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from evsort.inspection.events import RecordingChunk
from evsort.inspection.packets import packetize
from evsort.inspection.stages import StreamContext
from evsort.plugins.tracking import _table as TB
from evsort.plugins.tracking._layout import EventColumns
from evsort.plugins.tracking.kalman import CentreFilter
from evsort.plugins.tracking.meanshift import MeanShiftTracker


def _model(order, dt, q):
    F = np.zeros((3, 3))
    Q = np.zeros((3, 3))
    TB._fq(order, dt, q, F, Q)
    return F[:order, :order], Q[:order, :order]


@pytest.mark.parametrize("order", [2, 3])
def test_predict_and_update_rows_are_the_kalman_equations(order):
    rng = np.random.default_rng(order)
    T = np.zeros((2, TB.NCOL))
    s = rng.normal(0, 3, (2, 3))
    A = rng.normal(0, 1, (2, 3, 3))
    P = A @ A.transpose(0, 2, 1) + np.eye(3)  # symmetric positive definite
    T[1, TB.STATE : TB.STATE + 6] = s.ravel()
    T[1, TB.COV : TB.COV + 18] = P.ravel()
    dt, q, r, z = 0.7, 0.05, 1.3, (4.0, -2.0)
    F3, Q3 = np.zeros((3, 3)), np.zeros((3, 3))
    TB._fq(order, dt, q, F3, Q3)
    TB._predict_row(T, 1, order, dt, q, F3, Q3)
    TB._update_row(T, 1, order, z[0], z[1], r)
    F, Q = _model(order, dt, q)
    H = np.zeros((1, order))
    H[0, 0] = 1.0
    d = order
    for a in range(2):
        sp = F @ s[a, :d]
        Pp = F @ P[a, :d, :d] @ F.T + Q
        K = Pp @ H.T / (H @ Pp @ H.T + r)
        want_s = sp + (K * (z[a] - sp[0])).ravel()
        want_P = (np.eye(d) - K @ H) @ Pp
        got_s = T[1, TB.STATE + 3 * a : TB.STATE + 3 * a + d]
        got_P = T[1, TB.COV + 9 * a : TB.COV + 9 * a + 9].reshape(3, 3)[:d, :d]
        assert np.allclose(got_s, want_s, rtol=1e-12, atol=1e-12)
        assert np.allclose(got_P, want_P, rtol=1e-12, atol=1e-12)
    assert not T[0].any()  # other slots untouched


def _rts_reference(ts, states, covs, order, q):
    """Textbook RTS smoother with numpy's inverse."""
    out = states.copy()
    d = order
    for k in range(len(ts) - 2, -1, -1):
        F, Q = _model(order, (ts[k + 1] - ts[k]) / 1000.0, q)
        for a in range(2):
            Pk = covs[k, a, :d, :d]
            Pp = F @ Pk @ F.T + Q
            G = Pk @ F.T @ np.linalg.inv(Pp)
            out[k, a, :d] = states[k, a, :d] + G @ (out[k + 1, a, :d] - F @ states[k, a, :d])
    return out


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_smoother_matches_the_textbook_rts(model):
    rng = np.random.default_rng(5)
    f = CentreFilter(0.0, (10.0, 20.0), model=model, velocity=(1.0, 0.5))
    t = 0.0
    for _ in range(60):
        t += rng.uniform(200, 700)
        z = (10 + t / 1000 + rng.normal(0, 1), 20 + 0.5 * t / 1000 + rng.normal(0, 1))
        f.step(t, z if rng.uniform() > 0.2 else None)
    rows = f._hist[: f._n]
    order = 2 if model == "cv" else 3
    want = _rts_reference(rows[:, 1], rows[:, 2:8].reshape(-1, 2, 3), rows[:, 8:26].reshape(-1, 2, 3, 3), order, f.q)
    ts, got = f.smoothed()
    assert np.array_equal(ts, rows[:, 1])
    assert np.allclose(got[:, :, :order], want[:, :, :order], rtol=1e-9, atol=1e-9)


def _two_tracks():
    T = np.zeros((4, TB.NCOL))
    hist = np.zeros((8, TB.HCOL))
    hn = 0
    for k, (uid, cx, cy) in ((1, (7.0, 20.0, 20.0)), (3, (9.0, 60.0, 20.0))):
        T[k, TB.ALIVE], T[k, TB.UID] = 1.0, uid
        T[k, TB.X_PREV], T[k, TB.STATE] = cx - 2, cx  # moved 2 px right during the packet
        T[k, TB.Y_PREV], T[k, TB.STATE + 3] = cy, cy
        hn = TB._log(T, k, 1000.0, hist, hn)
    return T, hist, hn


def test_gather_gives_each_track_the_events_in_its_swept_box():
    T, hist, hn = _two_tracks()
    x = np.array([5, 13, 23, 30, 45, 50, 70, 21], np.uint16)
    y = np.array([20, 20, 20, 20, 20, 20, 20, 30], np.uint16)
    t = np.arange(8, dtype=np.int64)
    p = np.ones(8, np.int8)
    log = EventColumns(np.zeros(64, np.uint16), np.zeros(64, np.uint16), np.zeros(64, np.int64), np.zeros(64, np.int8))
    ev = EventColumns(x, y, t, p)
    n = TB.gather_into(ev, T, 10.0, hist, log, 0)
    # track uid 7 swept x 18..20 (box 8..30, y 10..30); uid 9 swept 58..60 (box 48..70)
    seg = lambda r: log.x[int(hist[r, TB.H_OFF]) : int(hist[r, TB.H_OFF] + hist[r, TB.H_CNT])].tolist()
    assert seg(0) == [13, 23, 30, 21] and seg(1) == [50, 70] and n == 6
    assert log.t[int(hist[0, TB.H_OFF]) : int(hist[0, TB.H_OFF]) + 4].tolist() == [1, 2, 3, 7]
    # too small a log: nothing counts, the caller grows it and asks again
    small = EventColumns(*(a[:7] for a in log))
    assert TB.gather_into(ev, T, 10.0, hist, small, 0) == -1


def test_compaction_keeps_live_tracks_histories_and_events_in_order():
    hist = np.zeros((6, TB.HCOL))
    # rows (uid, t): 7@1, 9@1, 7@2, 8@2, 9@3, 7@3; event segments laid out in another order
    rows = [(7, 1, 0, 2), (9, 1, 2, 1), (7, 2, 5, 2), (8, 2, 3, 2), (9, 3, 9, 1), (7, 3, 7, 2)]
    for r, (uid, t, off, cnt) in enumerate(rows):
        hist[r, 0], hist[r, 1], hist[r, TB.H_OFF], hist[r, TB.H_CNT] = uid, t, off, cnt
    owner = np.zeros(10, np.int64)
    for uid, _, off, cnt in rows:
        owner[off : off + cnt] = uid
    lt = np.arange(100, 110, dtype=np.int64)  # event "time" = its original place + 100
    lx, ly, lp = owner.astype(np.uint16), np.zeros(10, np.uint16), np.zeros(10, np.int8)
    hn, n = TB.compact_logs(hist, 6, np.array([7.0, 9.0]), lt, lx, ly, lp)
    assert hn == 5 and n == 8
    assert hist[:hn, 0].tolist() == [7, 9, 7, 9, 7] and hist[:hn, 1].tolist() == [1, 1, 2, 3, 3]
    for r in range(hn):
        a, c = int(hist[r, TB.H_OFF]), int(hist[r, TB.H_CNT])
        uid, t, off, cnt = [row for row in rows if row[0] == hist[r, 0] and row[1] == hist[r, 1]][0]
        assert lt[a : a + c].tolist() == list(range(100 + off, 100 + off + cnt))
        assert set(lx[a : a + c].tolist()) == {uid}


def test_track_rows_lists_one_tracks_history_in_order():
    hist = np.zeros((5, TB.HCOL))
    hist[:, 0] = [4, 2, 4, 4, 1]
    assert TB.track_rows(hist, 5, 4.0).tolist() == [0, 2, 3]
    assert TB.track_rows(hist, 3, 4.0).tolist() == [0, 2]


def _samples(out):
    return [
        (
            s.object_id,
            s.t_start_us,
            s.t_end_us,
            s.fully_visible_us,
            s.events.t.tolist(),
            s.events.x.tolist(),
            s.track.tolist(),
        )
        for s in out
    ]


def line(x0, y0, vx, vy):
    return lambda t: (x0 + vx * t / 1000.0, y0 + vy * t / 1000.0)


def _track(tracker, ev):
    out = []
    for pk in packetize([RecordingChunk(ev)], span_us=500):
        out += tracker.process(pk)
    return out + tracker.finish()


def test_tracker_recovers_when_the_event_log_overflows(disc_stream, monkeypatch):
    # the stage reserves log room from the tracks alive before a packet; tracks born in it (or
    # boxes that overlap) can need more, and then the hand-out is redone on a grown log
    paths = [(0, 40_000, line(60, 80, 3.0, 0)), (0, 40_000, line(60, 150, 3.0, 0))]
    ev = disc_stream(paths, noise_hz=1.0, seed=2)
    ref = MeanShiftTracker(roi_size=60, min_events=30)
    ref.setup(StreamContext(ev.width, ev.height))
    want = _samples(_track(ref, ev))
    assert len(want) == 2
    tr = MeanShiftTracker(roi_size=60, min_events=30)
    tr.setup(StreamContext(ev.width, ev.height))
    monkeypatch.setattr(MeanShiftTracker, "_reserve", lambda self, n: None)  # never room in advance
    tr._log = EventColumns(*(a[:16].copy() for a in tr._log))
    assert _samples(_track(tr, ev)) == want


def test_a_changed_callee_file_drops_the_callers_cache(tmp_path):
    # numba only checks the caller's own file; drop_stale_cache also checks the callee's
    pkg = tmp_path / "stalecheck"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    dep = "import numba\n\n\n@numba.njit(cache=True)\ndef f():\n    return {}\n"
    (pkg / "dep.py").write_text(dep.format(1))
    (pkg / "main.py").write_text(
        textwrap.dedent("""
        import numba
        from stalecheck import dep
        from evsort.inspection.numba_cache import drop_stale_cache

        @numba.njit(cache=True)
        def g():
            return dep.f()

        drop_stale_cache([g], [dep.__file__])
    """)
    )

    def run_g():
        code = "import stalecheck.main as m; print(m.g())"
        return subprocess.run(
            [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
        ).stdout.strip()

    assert run_g() == "1"
    (pkg / "dep.py").write_text(dep.format(2))
    assert run_g() == "2"


def test_layouts_name_every_column_once():
    from evsort.inspection.layout import Layout
    from evsort.plugins.tracking._layout import PARAMS

    for lay in (TB.TRACK, TB.HISTORY, TB.EVENT, PARAMS):
        cols = sorted(c for f, w in lay.fields for c in range(lay.offset(f), lay.offset(f) + w))
        assert cols == list(range(lay.size))
    # state and covariance are contiguous and in the same order in the table, the history and the events
    assert TB.COV - TB.STATE == TB.H_COV - TB.H_STATE == TB.E_COV - TB.E_STATE == 6
    row = np.arange(TB.NCOL, dtype=float)
    d = TB.TRACK.describe(row)
    assert d["uid"] == TB.UID and d["state"] == list(range(TB.STATE, TB.STATE + 6)) and d["handoff"] == TB.HANDOFF
    with pytest.raises(ValueError, match="missing"):
        PARAMS.pack(w=1)
    with pytest.raises(ValueError, match="twice"):
        Layout("x", ("a", "a"))
    bad = {"A": 0, "B": 2}
    with pytest.raises(RuntimeError, match="constant B"):
        Layout("x", ("a", "b")).verify(bad)


def _halves_tracks(first_young, oid_young):
    """A table with an older confirmed track (slot 0) and a younger one (slot 1), each holding a measurement."""
    T = np.zeros((4, TB.NCOL))
    for k, (first, oid) in enumerate([(0.0, 1.0), (first_young, oid_young)]):
        T[k, TB.ALIVE] = 1.0
        T[k, TB.UID] = 10.0 + k
        T[k, TB.OID] = oid
        T[k, TB.T_FIRST] = first
    centres = np.array([[112.0, 100.0], [88.0, 100.0]])
    measured = (centres, np.array([50.0, 60.0]), np.full((2, 2), 8.0))
    merges = (np.array([-1, 0]), np.array([[0.0] * 5, [100.0, 101.0, 20.0, 19.0, 55.0]]))
    assignment = (np.array([0, 1, -1, -1]), np.ones(2, np.bool_))
    return T, measured, merges, assignment


def test_a_young_track_on_one_half_of_an_older_ones_object_ends_and_the_older_takes_the_whole():
    T, measured, merges, assignment = _halves_tracks(first_young=8000.0, oid_young=0.0)
    ended = np.zeros((4, TB.EVENT.size))
    n_end = TB._resolve_merged(T, assignment, merges, measured, 10000.0, ended)
    assert n_end == 1 and ended[0, TB.E_UID] == 11.0 and ended[0, TB.E_KIND] == TB.DROPPED
    assert T[1, TB.ALIVE] == 0.0 and T[0, TB.ALIVE] == 1.0
    track_meas, meas_used = assignment
    assert track_meas.tolist() == [0, -1, -1, -1] and meas_used.all()
    assert measured[0][0].tolist() == [100.0, 101.0] and measured[2][0].tolist() == [20.0, 19.0]
    assert measured[1][0] == 55.0


def test_two_established_tracks_are_never_merged():
    T, measured, merges, assignment = _halves_tracks(first_young=1000.0, oid_young=2.0)
    ended = np.zeros((4, TB.EVENT.size))
    assert TB._resolve_merged(T, assignment, merges, measured, 10000.0, ended) == 0
    assert T[1, TB.ALIVE] == 1.0 and assignment[0].tolist() == [0, 1, -1, -1]
    assert measured[0].tolist() == [[112.0, 100.0], [88.0, 100.0]]


def test_a_merge_without_tracks_lets_only_the_whole_object_start_one():
    T, measured, merges, _ = _halves_tracks(first_young=8000.0, oid_young=0.0)
    assignment = (np.full(4, -1), np.zeros(2, np.bool_))
    assert TB._resolve_merged(T, assignment, merges, measured, 10000.0, np.zeros((4, TB.EVENT.size))) == 0
    assert assignment[1].tolist() == [False, True]  # measurement 1 (the half) is used up, 0 may start a track
    assert measured[0][0].tolist() == [100.0, 101.0]
