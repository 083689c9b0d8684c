"""Mean-shift + Kalman tracker on hand-made discs whose true paths are known."""

import numpy as np
import pytest

from evsort.inspection.errors import ConfigError
from evsort.inspection.events import RecordingChunk
from evsort.inspection.packets import packetize
from evsort.inspection.stages import StreamContext
from evsort.plugins.tracking.meanshift import MeanShiftTracker


def run(tracker, ev, span=500):
    tracker.setup(StreamContext(ev.width, ev.height))
    out = []
    for pk in packetize([RecordingChunk(ev)], span_us=span):
        out += tracker.process(pk)
    return out + tracker.finish()


def line(x0, y0, vx, vy, t0=0.0):
    return lambda t: (x0 + vx * (t - t0) / 1000.0, y0 + vy * (t - t0) / 1000.0)


def rms_on_visible(sample, path):
    tr = sample.track
    a, b = sample.fully_visible_us
    sel = (tr[:, 0] >= a) & (tr[:, 0] <= b)
    ex, ey = path(tr[sel, 0])
    return float(np.sqrt(np.mean((tr[sel, 1] - ex) ** 2 + (tr[sel, 2] - ey) ** 2)))


def test_one_disc_crossing_the_sensor(disc_stream):
    v = 4.0
    path = line(-30, 100, v, 0)
    t1 = (346 + 60) / v * 1000
    ev = disc_stream([(0, t1, path)], noise_hz=2.0)
    out = run(MeanShiftTracker(roi_size=60, min_events=30), ev)
    assert len(out) == 1
    s = out[0]
    assert rms_on_visible(s, path) < 1.0
    # ROI (60) fully inside while 30 <= x <= 316: t = 15 ms .. 86.5 ms
    a, b = s.fully_visible_us
    assert abs(a - 15000) <= 1000 and abs(b - 86500) <= 1000
    vx = s.track[:, 3][(s.track[:, 0] > a) & (s.track[:, 0] < b)]
    assert np.allclose(vx.mean(), v, atol=0.1)
    # motion-compensated events: the rim stays at radius 20 around the ROI centre (30, 30)
    e = s.events.time_slice(a, b)
    r = np.hypot(e.x + 0.5 - 30, e.y + 0.5 - 30)
    assert np.median(np.abs(r - 20)) < 1.5
    assert e.width == e.height == 60
    # one row per ms at least
    assert np.all(np.diff(s.track[:, 0]) <= 1000)


def test_two_discs_at_once_keep_their_identities(disc_stream):
    pa = line(-30, 70, 4.0, 0)
    pb = line(380, 190, -3.0, 0, t0=10_000)
    ev = disc_stream([(0, 101_500, pa), (10_000, 10_000 + 410 / 3.0 * 1000, pb)], noise_hz=2.0, seed=3)
    out = run(MeanShiftTracker(roi_size=60, min_events=30), ev)
    assert len(out) == 2
    by_dir = sorted(out, key=lambda s: s.track[:, 3].mean())
    assert rms_on_visible(by_dir[0], pb) < 1.0
    assert rms_on_visible(by_dir[1], pa) < 1.0
    assert len({s.object_id for s in out}) == 2


def test_confirmations_reject_short_bursts(disc_stream):
    # a blob that lives 1.5 ms cannot be confirmed 5 times in 500 µs packets
    burst = disc_stream([(10_000, 11_500, line(150, 120, 0, 0))], rate_per_ms=2000)
    assert run(MeanShiftTracker(roi_size=60, min_events=50, confirmations=5), burst) == []


def test_invalid_config_names_field_and_range():
    with pytest.raises(ConfigError, match=r"meanshift.roi_size.*>= 4"):
        MeanShiftTracker(roi_size=2)


def test_reset_forgets_tracks(disc_stream):
    ev = disc_stream([(0, 20_000, line(100, 100, 1.0, 0))])
    tr = MeanShiftTracker(roi_size=60, min_events=30)
    tr.setup(StreamContext(346, 260))
    for pk in packetize([RecordingChunk(ev)], span_us=500):
        tr.process(pk)
    assert tr.live_tracks > 0
    tr.reset()
    assert tr.live_tracks == 0 and tr.finish() == []


def test_no_objects_in_background_noise():
    import numpy as np

    from evsort.inspection.events import Events

    rng = np.random.default_rng(1)
    n = 346 * 260 * 5 // 10  # 5 Hz per pixel for 100 ms
    t = np.sort(rng.integers(0, 100_000, n))
    ev = Events(t, rng.integers(0, 346, n), rng.integers(0, 260, n), rng.choice([-1, 1], n), 346, 260)
    assert run(MeanShiftTracker(roi_size=60, min_events=50), ev) == []


def test_frames_are_cropped_to_the_roi(disc_stream):
    from evsort.inspection.events import Frames

    path = line(-30, 100, 4.0, 0)
    ev = disc_stream([(0, 101_500, path)], noise_hz=0.0)
    # frames every 10 ms whose pixel value encodes the column, so a crop reveals where it was cut
    ft = np.arange(5_000, 100_000, 10_000)
    img = np.tile(np.arange(346, dtype=np.uint16), (260, 1))
    frames = Frames(ft, np.stack([img] * len(ft)))
    tr = MeanShiftTracker(roi_size=60, min_events=30)
    tr.setup(StreamContext(346, 260))
    out = []
    for pk in packetize([RecordingChunk(ev, frames=frames)], span_us=500):
        out += tr.process(pk)
    out += tr.finish()
    (s,) = out
    assert s.frames is not None and len(s.frames) >= 8
    for t, crop in zip(s.frames.t, s.frames.images):
        assert crop.shape == (60, 60)
        cx, _ = path(np.array([t]))
        if 30 <= cx[0] <= 316:  # fully inside: the crop's left column is the ROI's left edge
            assert abs(int(crop[30, 0]) - (cx[0] - 30)) <= 2


def test_memory_follows_live_tracks_not_time(disc_stream):
    # 40 discs one after another: the logs must be compacted as tracks end
    paths = [(k * 30_000, k * 30_000 + 25_000, line(100, 60 + (k % 3) * 70, 2.0, 0, t0=k * 30_000)) for k in range(40)]
    ev = disc_stream(paths, rate_per_ms=800, noise_hz=1.0)
    tr = MeanShiftTracker(roi_size=60, min_events=30)
    tr.setup(StreamContext(346, 260))
    peak_log = 0
    found = 0
    for pk in packetize([RecordingChunk(ev)], span_us=500):
        found += len(tr.process(pk))
        peak_log = max(peak_log, tr._ln)
    found += len(tr.finish())
    assert found == 40
    per_object = len(ev) / 40
    assert peak_log < 4 * per_object  # a few objects' worth, never the whole recording


def test_packets_longer_than_the_weight_table(disc_stream):
    # the time-weight table covers 1024 µs at first and grows for longer packets
    path = line(-30, 100, 4.0, 0)
    ev = disc_stream([(0, 101_500, path)], noise_hz=2.0)
    tr = MeanShiftTracker(roi_size=60, min_events=30, time_scale_us=3000.0)
    tr.setup(StreamContext(ev.width, ev.height))
    out = []
    for pk in packetize([RecordingChunk(ev)], span_us=1500):
        out += tr.process(pk)
    assert tr._kernel.time_weights.shape[0] > 1500
    out += tr.finish()
    assert len(out) == 1 and rms_on_visible(out[0], path) < 1.5
