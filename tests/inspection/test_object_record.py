"""ObjectRecord: what front ends keep of an object once its sample is gone."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.events import Events
from evsort.inspection.object_record import ObjectRecord, bounded_track
from evsort.inspection.objects import ObjectSample


def _sample(n_rows=1000, n_events=500):
    t = np.arange(n_rows) * 1000.0 + 5000
    track = np.stack([t, 10 + 0.5 * np.arange(n_rows), np.full(n_rows, 20.0), np.full(n_rows, 0.5),
                      np.linspace(-1, 1, n_rows)], axis=1)
    ev = Events(np.sort(np.linspace(5000, t[-1], n_events).astype(np.int64)), np.zeros(n_events, np.uint16),
                np.zeros(n_events, np.uint16), np.ones(n_events, np.int8), 40, 40)
    return ObjectSample(7, 40, ev, 5000, int(t[-1]), track, fully_visible_us=(6000, 9000), label="a",
                        source="rec.h5", sensor_size=(346, 260), window_us=(6000, 8000))


def test_bounded_track_keeps_first_last_and_a_fixed_stride():
    tr = np.arange(50, dtype=np.float64).repeat(5).reshape(50, 5)
    kept = bounded_track(tr, 10)
    assert list(kept[:, 0]) == [0, 6, 12, 18, 24, 30, 36, 42, 48, 49]  # stride ceil(49 / 9) = 6, then the last
    assert kept[0, 0] == 0 and kept[-1, 0] == 49 and len(kept) <= 10
    assert np.all(np.diff(kept[:, 0]) > 0)
    assert np.array_equal(bounded_track(tr, 50), tr) and bounded_track(tr, 50) is not tr
    assert bounded_track(tr[:0], 10).shape == (0, 5)


@pytest.mark.parametrize("n", [2, 3, 100, 257, 1000, 1001])
def test_bounded_track_never_exceeds_the_budget(n):
    tr = np.arange(n, dtype=np.float64).repeat(5).reshape(n, 5)
    for budget in (2, 3, 16, 256):
        kept = bounded_track(tr, budget)
        assert len(kept) <= budget and kept[0, 0] == 0 and kept[-1, 0] == n - 1


def test_record_from_sample_keeps_the_summary_and_no_events():
    s = _sample()
    r = ObjectRecord.from_sample(s, max_track_points=256)
    assert (r.object_id, r.t_start_us, r.t_end_us, r.n_events) == (7, 5000, 1004000, 500)
    assert r.fully_visible_us == (6000, 9000) and r.window_us == (6000, 8000)
    assert (r.label, r.source, r.roi_size, r.sensor_size) == ("a", "rec.h5", 40, (346, 260))
    assert r.track_rows == 1000 and len(r.track) <= 256 and r.track_decimated
    # the mean velocity is that of the full track, not of the kept rows
    assert r.mean_velocity_px_per_ms == pytest.approx((0.5, 0.0), abs=1e-12)
    assert r.handoff_us is None
    assert not any(isinstance(v, (Events, ObjectSample)) for v in vars(r).values())
    assert not np.shares_memory(r.track, s.track)
    x, y, vx, _ = r.centre_at(5000 + 500_000)
    assert (x, y, vx) == pytest.approx((260.0, 20.0, 0.5))
    assert r.with_label("b").label == "b" and r.label == "a"
    assert r.nbytes < 12_000


def test_record_of_a_sample_without_track_or_span():
    s = _sample()
    s.track = np.zeros((0, 5))
    s.fully_visible_us = None
    r = ObjectRecord.from_sample(s)
    assert r.mean_velocity_px_per_ms == (0.0, 0.0) and r.fully_visible_us is None and r.track_rows == 0
    assert np.isnan(r.centre_at(0)[0])


def test_record_takes_the_hand_off_time_when_the_sample_has_one():
    s = _sample()
    s.handoff_us = 123_000  # tracking2's early hand-off adds this field
    assert ObjectRecord.from_sample(s).handoff_us == 123_000
