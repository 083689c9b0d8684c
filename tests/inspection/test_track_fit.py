"""The sorter's track fit: known polynomials come back exactly, and the covariance is that of least squares."""

import numpy as np
import pytest

from evsort.inspection.track_fit import fit_state


def _rows(t_us, x, y):
    return np.column_stack([t_us, x, y])


def test_a_parabola_and_a_line_come_back_at_the_newest_row():
    t = np.arange(0, 40_001, 500, dtype=np.float64)
    tau = (t - t[-1]) / 1000.0
    x = 120.0 + 2.5 * tau + 0.5 * 0.004 * tau**2
    y = 80.0 - 1.5 * tau
    st = fit_state(_rows(t, x, y), 2, 7)
    assert st.object_id == 7 and st.t_us == 40_000.0
    assert (st.x_px, st.y_px) == pytest.approx((120.0, 80.0), abs=1e-9)
    assert (st.vx_px_per_ms, st.vy_px_per_ms) == pytest.approx((2.5, -1.5), abs=1e-9)
    assert (st.ax_px_per_ms2, st.ay_px_per_ms2) == pytest.approx((0.004, 0.0), abs=1e-10)
    assert np.abs(st.covariance).max() < 1e-12  # no residual: no spread


def test_the_covariance_equals_least_squares_on_noisy_rows():
    rng = np.random.default_rng(3)
    t = np.arange(0, 30_001, 500, dtype=np.float64)
    x = 10 + 4.0 * t / 1000 + rng.normal(0, 0.7, t.size)
    y = 50 + 0.5 * t / 1000 + rng.normal(0, 0.3, t.size)
    for deg in (1, 2):
        st = fit_state(_rows(t, x, y), deg, 1)
        tm = (t - t[-1]) / 1000.0
        X = np.vander(tm, deg + 1, increasing=True)
        j = np.diag([1.0, 1.0, 2.0])[: deg + 1, : deg + 1]
        for axis, v in enumerate((x, y)):
            coef, *_ = np.linalg.lstsq(X, v, rcond=None)
            resid = v - X @ coef
            s2 = resid @ resid / (t.size - deg - 1)
            want = j @ (s2 * np.linalg.inv(X.T @ X)) @ j.T
            assert st.covariance[axis][: deg + 1, : deg + 1] == pytest.approx(want, rel=1e-9, abs=1e-15)
            got = (st.x_px, st.vx_px_per_ms) if axis == 0 else (st.y_px, st.vy_px_per_ms)
            assert got == pytest.approx(tuple(coef[:2]), rel=1e-10, abs=1e-10)
        assert np.all(st.covariance[:, deg + 1 :, :] == 0)


def test_too_few_rows_give_the_newest_row_and_repeated_times_do_not_fail():
    st = fit_state(np.array([[1000.0, 5.0, 6.0, 1.0, 2.0], [2000.0, 6.0, 8.0, 1.0, 2.0]]), 2, 3)
    assert (st.t_us, st.x_px, st.y_px, st.vx_px_per_ms, st.vy_px_per_ms) == (2000.0, 6.0, 8.0, 1.0, 2.0)
    assert st.covariance is None
    same_t = np.array([[1000.0, 5.0, 6.0], [1000.0, 5.2, 6.1], [1000.0, 5.1, 6.2]])
    st = fit_state(same_t, 1, 3)  # one distinct time: no velocity to see; the minimum-norm fit, no error
    assert np.isfinite(st.x_px) and np.isfinite(st.vx_px_per_ms)


def test_the_summarys_percentiles_equal_numpys():
    from evsort.inspection.objects import _percentiles

    rng = np.random.default_rng(5)
    for n in (10, 11, 57, 4096, 4097):
        for a in (rng.normal(0, 9, n), rng.integers(-30, 30, n).astype(np.float64)):
            want = np.percentile(a, (2.0, 98.0))
            assert _percentiles(a, 2.0, 98.0) == (float(want[0]), float(want[1]))


def test_rows_in_span_matches_the_boolean_mask():
    from evsort.inspection.track_fit import rows_in_span

    t = np.array([0.0, 10.0, 20.0, 30.0, 40.0])
    assert rows_in_span(t, 10, 30) == (1, 4, True)  # both ends inclusive, as the mask t >= lo & t <= hi
    assert rows_in_span(t, 41, 50) == (0, 0, True)  # none inside
    assert rows_in_span(t, -5, 100) == (0, 5, True)
    # out of time order: the inside rows are not together and the caller must take the mask
    assert rows_in_span(np.array([10.0, 50.0, 20.0]), 0, 30) == (0, 3, False)


def test_summary_of_a_track_out_of_time_order_uses_the_rows_inside_the_span():
    from evsort.inspection.events import Events
    from evsort.inspection.objects import ObjectSample, ObjectSummary

    t = np.array([0.0, 1000.0, 2000.0, 9000.0, 3000.0, 4000.0])
    track = np.column_stack([t, 2.0 * t / 1000.0, 5.0 + 0 * t, 2.0 + 0 * t, 0 * t])
    sample = ObjectSample(1, 32, Events.empty(32, 32), 0, 9000, track, fully_visible_us=(1000, 4000))
    s = ObjectSummary.from_sample(sample, extent=False)
    # the rows at 1000, 2000, 3000, 4000 µs (the 9000 µs row between them is left out): x = 2 px/ms · t
    np.testing.assert_array_equal(s.fit_rows[:, 0], [1000.0, 2000.0, 3000.0, 4000.0])
    assert s.state.t_us == 4000.0
    assert abs(s.state.vx_px_per_ms - 2.0) < 1e-12 and abs(s.state.x_px - 8.0) < 1e-12
