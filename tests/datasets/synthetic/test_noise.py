"""Background activity and hot pixels come out at the configured rates."""

from __future__ import annotations

import numpy as np

from evsort.datasets.synthetic import simulate
from evsort.datasets.synthetic.noise import (
    HotPixel,
    HotPixelSource,
    background_activity,
)


def _blank(**kw):
    # no objects: 1.02 s of black sensor, only noise
    return simulate("freefall", objects=0, seed=9, lead_in_us=0, tail_us=1_020_000, frames=False, **kw)


def test_background_activity_rate_on_a_blank_scene():
    rec = _blank(noise_hz=2.0, hot_pixels=0, noise_on_fraction=0.6)
    ev = rec.read_all().events
    seconds = rec.duration_us / 1e6
    rate = len(ev) / (rec.width * rec.height * seconds)
    assert abs(rate - 2.0) / 2.0 < 0.03
    assert abs(np.mean(ev.p > 0) - 0.6) < 0.01
    # uncorrelated in space: every part of the sensor gets its share
    quad = np.histogram2d(ev.x, ev.y, bins=[2, 2], range=[[0, 346], [0, 260]])[0]
    assert quad.min() > 0.95 * quad.mean()


def test_hot_pixel_rates_on_a_blank_scene():
    rec = _blank(noise_hz=0.0, hot_pixels=3, hot_rate_hz=(200, 2000))
    ev = rec.read_all().events
    seconds = rec.duration_us / 1e6
    hot = rec.truth["hot_pixels"]
    assert len(hot) == 3
    pix = ev.y.astype(np.int64) * rec.width + ev.x
    for x, y, rate in hot:
        n = np.count_nonzero(pix == y * rec.width + x)
        assert abs(n / seconds - rate) / rate < 0.10
    assert set(np.unique(pix)) == {y * rec.width + x for x, y, _ in hot}


def test_hot_pixels_are_regular_and_continue_across_segments():
    src = HotPixelSource([HotPixel(1, 2, 1000.0, 1.0)], np.random.default_rng(0))
    t = np.concatenate([src.events(s, s + 7_000)[0] for s in range(0, 700_000, 7_000)])
    assert abs(len(t) - 700) < 35
    gaps = np.diff(t)
    assert gaps.min() >= 0
    assert 0.35 < gaps.std() / gaps.mean() < 0.65  # Gamma(4) intervals: more regular than Poisson


def test_background_activity_columns():
    t, x, y, p = background_activity(np.random.default_rng(1), 1000, 2000, 100, 50, 1000.0, 0.5)
    assert t.dtype == np.int64 and x.dtype == np.uint16 and p.dtype == np.int8
    assert t.min() >= 1000 and t.max() < 2000 and x.max() < 100 and y.max() < 50
    assert abs(len(t) - 5000) < 300
