"""Ejection-line geometry, crossing prediction, track-state fitting and the stream clock."""

import math

import numpy as np
import pytest
from evsort.inspection.clock import RING, StreamClock
from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events
from evsort.inspection.objects import ObjectSample, ObjectSummary, TrackState
from evsort.inspection.sorting import (
    EjectionLine,
    crossing_roots,
    extrapolate,
    predict_crossing,
)


def test_constant_velocity_crosses_a_vertical_line_at_the_known_time_and_place():
    line = EjectionLine((446.0, 0.0), (446.0, 260.0))
    st = TrackState(1, 10_000.0, 300.0, 100.0, 4.0, 0.5)  # 146 px to go at 4 px/ms: 36.5 ms
    c = predict_crossing(st, line)
    assert c.t_us == pytest.approx(10_000 + 36_500)
    assert c.x_px == pytest.approx(446.0)
    assert c.y_px == pytest.approx(100.0 + 0.5 * 36.5)
    assert c.along_px == pytest.approx(c.y_px)


def test_free_fall_crossing_solves_the_quadratic():
    line = EjectionLine((0.0, 360.0), (346.0, 360.0))
    g = 0.035  # px/ms²
    st = TrackState(1, 0.0, 100.0, 200.0, 1.0, 2.0, 0.0, g)
    c = predict_crossing(st, line)
    tau = (-2.0 + math.sqrt(4.0 + 2 * g * 160.0)) / g  # 160 = 200 + 2τ + gτ²/2 solved for τ
    assert c.t_us == pytest.approx(tau * 1000.0)
    assert c.x_px == pytest.approx(100.0 + tau)
    # the constant-velocity model ignores the acceleration
    assert predict_crossing(st, line, "cv").t_us == pytest.approx(80_000.0)


def test_moving_away_never_crosses_and_a_past_crossing_counts_only_within_the_allowance():
    line = EjectionLine((446.0, 0.0), (446.0, 260.0))
    away = TrackState(1, 0.0, 300.0, 100.0, -4.0, 0.0)
    assert predict_crossing(away, line) is None
    past = TrackState(1, 0.0, 450.0, 100.0, 4.0, 0.0)  # crossed 1 ms before the state
    assert predict_crossing(past, line) is None
    c = predict_crossing(past, line, past_us=2000)
    assert c.t_us == pytest.approx(-1000.0)


def test_stable_roots_for_a_tiny_acceleration():
    roots = crossing_roots(-100.0, 4.0, 1e-12)
    assert roots[-1] == pytest.approx(25.0, rel=1e-9) or roots[0] == pytest.approx(25.0, rel=1e-9)
    assert crossing_roots(1.0, 0.0, 0.0) == []


def test_nozzles_cover_the_object_width():
    line = EjectionLine((0.0, 0.0), (0.0, 100.0), nozzles=10, pitch_px=10.0, offset_px=5.0)
    assert line.nozzles_for(5.0) == (0,)
    assert line.nozzles_for(14.9) == (1,)
    assert line.nozzles_for(25.0, width_px=20.0) == (1, 2, 3)  # [15, 35] touches 1..3
    assert line.nozzles_for(15.0, width_px=10.0) == (1,)  # [10, 20] ends on the border of nozzle 2
    assert line.nozzles_for(-30.0) == ()
    assert line.nozzles_for(98.0, width_px=30.0) == (8, 9)


def test_millimetre_line_scales_with_the_calibration():
    line = EjectionLine.from_units((10.0, 0.0), (10.0, 50.0), 5, 10.0, 5.0, px_per_unit=4.0)
    assert line.p0 == (40.0, 0.0) and line.pitch_px == 40.0 and line.offset_px == 20.0
    with pytest.raises(ConfigError, match="must differ"):
        EjectionLine((1.0, 1.0), (1.0, 1.0))


def _sample(track, fully_visible=None, model=None):
    ev = Events(np.array([0], np.int64), np.array([0]), np.array([0]), np.array([1], np.int8), 10, 10)
    s = ObjectSample(3, 10, ev, int(track[0][0]), int(track[-1][0]), np.asarray(track, float), fully_visible)
    if model:
        s.features["motion_model"] = model
    return s


def test_summary_fits_velocity_over_the_fully_visible_span():
    t = np.arange(0, 60_001, 1000.0)
    x = 10 + 4.0 * t / 1000
    x[t > 50_000] -= (t[t > 50_000] - 50_000) / 1000 * 2.0  # leaving the view: the centre lags
    track = np.stack([t, x, np.full_like(t, 80.0), np.full_like(t, 3.0), np.zeros_like(t)], axis=1)
    summ = ObjectSummary.from_sample(_sample(track, (5000, 50_000)))
    st = summ.state
    assert st.t_us == 50_000
    assert st.vx_px_per_ms == pytest.approx(4.0)
    assert st.x_px == pytest.approx(210.0)
    assert st.ax_px_per_ms2 == 0.0
    assert summ.window_end_us == 60_000


def test_summary_fits_acceleration_for_constant_acceleration_tracks():
    t = np.arange(0, 40_001, 1000.0)
    tm = t / 1000
    y = 5 + 1.5 * tm + 0.5 * 0.03 * tm**2
    track = np.stack([t, np.full_like(t, 50.0), y, np.zeros_like(t), 1.5 + 0.03 * tm], axis=1)
    st = ObjectSummary.from_sample(_sample(track, None, "ca")).state
    assert st.ay_px_per_ms2 == pytest.approx(0.03)
    assert st.vy_px_per_ms == pytest.approx(1.5 + 0.03 * 40)
    assert extrapolate(st, 50_000.0)[1] == pytest.approx(5 + 1.5 * 50 + 0.015 * 2500)


def test_clock_finds_the_packet_that_holds_a_time():
    clk = StreamClock()
    assert clk.arrival_ns(0) is None
    for k in range(10):
        clk.tick(500 * (k + 1), 1000 * k)
    assert clk.now_us == 5000
    assert clk.arrival_ns(0) == 0
    assert clk.arrival_ns(499) == 0
    assert clk.arrival_ns(500) == 1000
    assert clk.arrival_ns(4999) == 9000
    assert clk.arrival_ns(5000) is None  # not arrived yet
    assert clk.processing_latency_ns(1200, now_ns=10_000) == 8000


def test_clock_forgets_packets_older_than_its_ring():
    clk = StreamClock()
    for k in range(RING + 5):
        clk.tick(k + 1, k)
    assert clk.arrival_ns(0) is None
    assert clk.arrival_ns(RING + 3) == RING + 3


def test_only_crossings_away_from_the_camera_count():
    line = EjectionLine((446.0, 0.0), (446.0, 260.0))
    coming_back = TrackState(1, 0.0, 450.0, 100.0, -4.0, 0.0)  # would cross towards the sensor in 1 ms
    assert predict_crossing(coming_back, line) is not None
    assert predict_crossing(coming_back, line, upstream=(173.0, 130.0)) is None
    leaving = TrackState(1, 0.0, 300.0, 100.0, 4.0, 0.0)
    assert predict_crossing(leaving, line, upstream=(173.0, 130.0)).t_us == pytest.approx(36_500.0)
