"""Early hand-off of the mean-shift tracker, its object updates, and independence from the packet cut."""

import numpy as np
import pytest

from evsort.inspection.events import RecordingChunk
from evsort.inspection.objects import ObjectUpdate
from evsort.inspection.packets import packetize
from evsort.inspection.stages import StreamContext
from evsort.plugins.tracking.meanshift import MeanShiftTracker


def chunks(ev, n):
    for i in range(0, len(ev), n):
        yield RecordingChunk(ev[i : i + n])


def line(x0, y0, vx, vy, t0=0.0):
    return lambda t: (x0 + vx * (np.asarray(t) - t0) / 1000.0, y0 + vy * (np.asarray(t) - t0) / 1000.0)


def run(tracker, source, span=500, updates=None):
    """Samples in the order they were handed on (each with the packet end at that moment)."""
    ctx = StreamContext(346, 260)
    if updates is not None:
        ctx.updates.subscribe(updates.append)
    tracker.setup(ctx)
    out = []
    for pk in packetize(source, span_us=span):
        for s in tracker.process(pk):
            out.append((s, int(pk.t_end)))
    return out + [(s, None) for s in tracker.finish()]


@pytest.fixture
def crossing(disc_stream):
    # ROI (60) wholly on the sensor while 30 <= x <= 316: t = 15 .. 86.5 ms; the disc leaves at 101.5 ms
    return disc_stream([(0, 101_500, line(-30, 100, 4.0, 0))], noise_hz=2.0)


def test_sample_is_handed_on_when_the_roi_starts_to_leave(crossing):
    updates: list[ObjectUpdate] = []
    out = run(MeanShiftTracker(roi_size=60, min_events=30), [RecordingChunk(crossing)], updates=updates)
    assert len(out) == 1
    s, emitted_at = out[0]
    assert emitted_at == s.handoff_us  # emitted in the packet it names
    assert 86_500 <= s.handoff_us <= 88_500
    a, b = s.fully_visible_us
    assert abs(a - 15_000) <= 1000 and abs(b - 86_500) <= 1000
    assert s.t_end_us <= s.handoff_us  # the sample holds what was seen up to the hand-off
    st = s.handoff_state
    assert st.object_id == s.object_id and st.t_us <= s.handoff_us
    assert abs(st.vx_px_per_ms - 4.0) < 0.2 and abs(st.vy_px_per_ms) < 0.2
    assert abs(st.x_px - (-30 + 4.0 * st.t_us / 1000)) < 2.0
    assert st.covariance.shape == (2, 3, 3) and np.all(st.covariance[:, 2, :] == 0)  # cv: no acceleration
    assert np.all(np.linalg.eigvalsh(st.covariance[:, :2, :2]) > 0)
    # later states: one per packet after the hand-off, then a final one when the track ends
    assert updates and all(u.object_id == s.object_id for u in updates)
    assert [u.final for u in updates] == [False] * (len(updates) - 1) + [True]
    ts = [u.state.t_us for u in updates]
    assert ts[0] > s.handoff_us - 500 and np.all(np.diff(ts[:-1]) > 0)
    assert ts[-1] == ts[-2]  # the final update repeats the last state (the track ended without a step)
    assert len(updates) >= 20  # the disc stays in view ~15 ms (30 packets) after the hand-off
    x_pred = updates[0].state.position_at(100_000)[0]
    assert abs(x_pred - (-30 + 400)) < 3.0  # a state near the hand-off predicts the exit


def test_track_end_mode_emits_when_the_track_ends_without_updates(crossing):
    updates: list[ObjectUpdate] = []
    out = run(
        MeanShiftTracker(roi_size=60, min_events=30, handoff="track_end"), [RecordingChunk(crossing)], updates=updates
    )
    assert len(out) == 1
    s, emitted_at = out[0]
    assert s.handoff_us >= 101_500 and (emitted_at is None or emitted_at == s.handoff_us)
    assert s.t_end_us > 95_000
    assert updates == []


def test_no_updates_built_without_subscribers(crossing):
    tr = MeanShiftTracker(roi_size=60, min_events=30)
    out = run(tr, [RecordingChunk(crossing)])
    assert len(out) == 1 and out[0][0].handoff_state is not None


def test_an_object_that_never_fits_is_emitted_when_its_track_ends(disc_stream):
    # a disc along the top edge: its ROI (60) never lies wholly on the sensor (centre y = 20)
    ev = disc_stream([(0, 101_500, line(-30, 20, 4.0, 0))], noise_hz=2.0)
    out = run(MeanShiftTracker(roi_size=60, min_events=30), [RecordingChunk(ev)])
    assert len(out) == 1
    s, _ = out[0]
    assert s.fully_visible_us is None and s.handoff_us >= 100_000


def _summary(out):
    return [(s.object_id, s.fully_visible_us, s.handoff_us, s.track) for s, _ in out]


def test_result_does_not_depend_on_how_the_stream_is_cut(disc_stream):
    """Chunk boundaries change nothing; another packet span moves centres < 0.5 px, spans and hand-offs < 1 packet."""
    pa = line(-30, 70, 4.0, 0)
    pb = line(380, 190, -3.0, 0, t0=10_000)
    ev = disc_stream([(0, 101_500, pa), (10_000, 10_000 + 410 / 3.0 * 1000, pb)], noise_hz=2.0, seed=3)
    ref = run(MeanShiftTracker(roi_size=60, min_events=30), [RecordingChunk(ev)])
    assert len(ref) == 2
    # the same packets from differently cut chunks: identical results
    again = run(MeanShiftTracker(roi_size=60, min_events=30), chunks(ev, 7_777))
    for (i, fv, h, tr), (i2, fv2, h2, tr2) in zip(_summary(ref), _summary(again), strict=True):
        assert (i, fv, h) == (i2, fv2, h2) and np.array_equal(tr, tr2)
    # another packet span: the same objects within the documented tolerance
    other = run(MeanShiftTracker(roi_size=60, min_events=30), [RecordingChunk(ev)], span=400)
    assert len(other) == 2
    for (s, _), (s2, _) in zip(
        sorted(ref, key=lambda r: r[0].t_start_us), sorted(other, key=lambda r: r[0].t_start_us)
    ):
        assert abs(s.fully_visible_us[0] - s2.fully_visible_us[0]) <= 500
        assert abs(s.fully_visible_us[1] - s2.fully_visible_us[1]) <= 500
        assert abs(s.handoff_us - s2.handoff_us) <= 500
        a, b = s.fully_visible_us
        grid = np.arange(a, b, 1000.0)
        dx = np.interp(grid, s.track[:, 0], s.track[:, 1]) - np.interp(grid, s2.track[:, 0], s2.track[:, 1])
        dy = np.interp(grid, s.track[:, 0], s.track[:, 2]) - np.interp(grid, s2.track[:, 0], s2.track[:, 2])
        assert np.sqrt(np.mean(dx**2 + dy**2)) < 0.5


def test_object_extent_span_hands_off_when_the_object_itself_starts_to_leave(crossing):
    # the disc (radius 20, rim events ~0.7 px spread) reaches the right edge (345.5) at x = 325: t ~ 88.8 ms;
    # the ROI (60) starts to leave at x = 316: t = 86.5 ms
    roi_out = run(MeanShiftTracker(roi_size=60, min_events=30), [RecordingChunk(crossing)])
    obj_out = run(MeanShiftTracker(roi_size=60, min_events=30, handoff_span="object"), [RecordingChunk(crossing)])
    assert len(roi_out) == len(obj_out) == 1
    h_roi, h_obj = roi_out[0][0].handoff_us, obj_out[0][0].handoff_us
    assert 86_500 <= h_roi <= 88_500
    assert 88_000 <= h_obj <= 91_000 and h_obj > h_roi
