"""The DVS pixel model on single pixels with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evsort.datasets.synthetic.pixel_model import (
    PixelParams,
    draw_thresholds,
    hash_normal,
    pixel_trace,
)
from evsort.inspection.errors import ConfigError

IDEAL = PixelParams(
    threshold_on=0.2, threshold_off=0.25, threshold_sigma=0.0, refractory_us=0.0, cutoff_hz=0.0, jitter_us=0.0
)


def step(level_from: float, level_to: float, t_step: float = 1000.0, dt: float = 10.0, t_end: float = 5000.0):
    t = np.arange(0.0, t_end + dt, dt)
    u = np.where(t < t_step, level_from, level_to)
    return t, u


@pytest.mark.parametrize("m", [1, 3, 7])
def test_step_up_of_m_thresholds_gives_m_on_events(m):
    t, u = step(0.0, m * 0.2 + 0.05)
    et, ep = pixel_trace(t, u, IDEAL, reference=0.0)
    assert len(et) == m
    assert np.all(ep == 1)
    # the step happens between the samples at 990 and 1000 µs: sub-step timestamps in between
    assert np.all((et > 990.0) & (et <= 1000.0))
    assert np.all(np.diff(et) > 0)


@pytest.mark.parametrize("m", [1, 4])
def test_step_down_gives_m_off_events(m):
    t, u = step(0.0, -(m * 0.25 + 0.1))
    et, ep = pixel_trace(t, u, IDEAL, reference=0.0)
    assert len(et) == m
    assert np.all(ep == -1)


def test_crossing_time_interpolated_on_a_ramp():
    # log intensity rises 0.1 per 100 µs: the level 0.2 is crossed at t = 200 µs exactly
    t = np.arange(0.0, 1101.0, 100.0)
    u = t / 1000.0
    et, ep = pixel_trace(t, u, IDEAL, reference=0.0)
    np.testing.assert_allclose(et, [200.0, 400.0, 600.0, 800.0, 1000.0], atol=1e-6)
    et, _ = pixel_trace(t, -u, IDEAL, reference=0.0)
    np.testing.assert_allclose(et, [250.0, 500.0, 750.0, 1000.0], atol=1e-6)
    assert np.all(ep == 1)


def test_constant_input_gives_no_events():
    t = np.arange(0.0, 100_000.0, 50.0)
    for params in (IDEAL, PixelParams(refractory_us=100, cutoff_hz=500, jitter_us=10)):
        et, _ = pixel_trace(t, np.full(t.shape, -1.3), params, reference=-1.3 + 0.1)
        assert len(et) == 0


def test_refractory_spacing_and_fewer_events_for_fast_edges():
    # a fast ramp over 10 thresholds in 500 µs
    t = np.arange(0.0, 3001.0, 5.0)
    u = np.clip((t - 1000.0) / 500.0, 0.0, 1.0) * 2.05
    free, _ = pixel_trace(t, u, IDEAL, reference=0.0)
    assert len(free) == 10
    refr = PixelParams(
        threshold_on=0.2, threshold_off=0.25, threshold_sigma=0.0, refractory_us=120.0, cutoff_hz=0.0, jitter_us=0.0
    )
    et, ep = pixel_trace(t, u, refr, reference=0.0)
    assert np.all(np.diff(et) >= 120.0 - 1e-9)
    # held in reset for 120 µs after each event: the changes meanwhile are lost
    assert 2 <= len(et) < 10
    assert np.all(ep == 1)


def test_refractory_does_not_lose_slow_changes():
    # crossings 1 ms apart, refractory 0.1 ms: every threshold still gives an event
    t = np.arange(0.0, 10_001.0, 20.0)
    u = t / 10_000.0 * 2.05
    p = PixelParams(
        threshold_on=0.2, threshold_off=0.25, threshold_sigma=0.0, refractory_us=100.0, cutoff_hz=0.0, jitter_us=0.0
    )
    et, _ = pixel_trace(t, u, p, reference=0.0)
    assert len(et) >= 9  # the reference picks up ~2 µs of drift per reset, at most one event lost


def test_low_pass_delays_the_first_event():
    # first-order response to a step of 1.0: the 0.2 level is reached at tau * ln(1 / 0.8)
    cutoff = 1000.0
    tau = 1e6 / (2 * math.pi * cutoff)
    p = PixelParams(
        threshold_on=0.2, threshold_off=0.25, threshold_sigma=0.0, refractory_us=0.0, cutoff_hz=cutoff, jitter_us=0.0
    )
    t, u = step(0.0, 1.0, t_step=1000.0, dt=1.0, t_end=4000.0)
    et, ep = pixel_trace(t, u, p, reference=0.0)
    # the level 1.0 itself is only approached: four events
    assert len(et) == 4 and np.all(ep == 1)
    expected = [999.5 + tau * math.log(1.0 / (1.0 - 0.2 * k)) for k in range(1, 5)]
    np.testing.assert_allclose(et, expected, atol=1.0)
    # the unfiltered pixel fires all its events within the step's sample interval
    ideal, _ = pixel_trace(t, u, IDEAL, reference=0.0)
    assert ideal[-1] <= 1000.0 < et[1]


def test_jitter_is_deterministic_and_clipped():
    t, u = step(0.0, 3.05, dt=10.0)
    p = PixelParams(
        threshold_on=0.2, threshold_off=0.25, threshold_sigma=0.0, refractory_us=0.0, cutoff_hz=0.0, jitter_us=40.0
    )
    a, _ = pixel_trace(t, u, p, reference=0.0, seed=7)
    b, _ = pixel_trace(t, u, p, reference=0.0, seed=7)
    c, _ = pixel_trace(t, u, p, reference=0.0, seed=8)
    exact, _ = pixel_trace(t, u, IDEAL, reference=0.0)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert len(a) == len(exact) == 15
    dev = a - exact
    assert np.all(np.abs(dev) <= 3 * 40.0 + 1e-9)
    assert dev.std() > 5.0


def test_hash_normal_is_standard_normal():
    z = np.array([hash_normal(np.uint64(k)) for k in range(20_000)])
    assert abs(z.mean()) < 0.03
    assert abs(z.std() - 1.0) < 0.03


def test_threshold_mismatch():
    p = PixelParams(threshold_on=0.3, threshold_off=0.2, threshold_sigma=0.03)
    on, off = draw_thresholds(p, np.random.default_rng(0), 100, 200)
    assert on.shape == (100, 200)
    assert abs(on.mean() - 0.3) < 0.002 and abs(on.std() - 0.03) < 0.002
    assert abs(off.mean() - 0.2) < 0.002
    assert on.min() >= p.threshold_min


@pytest.mark.parametrize(
    "bad", [dict(threshold_on=0.0), dict(refractory_us=-1.0), dict(cutoff_hz=float("nan")), dict(dark=0.0)]
)
def test_bad_pixel_parameters(bad):
    with pytest.raises(ConfigError):
        PixelParams(**bad)


def test_pixel_trace_input_checks():
    with pytest.raises(ConfigError):
        pixel_trace([0.0, 0.0, 1.0], [0.0, 0.1, 0.2], IDEAL)
    with pytest.raises(ConfigError):
        pixel_trace([0.0], [0.0], IDEAL)
