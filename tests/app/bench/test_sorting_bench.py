"""``evsort bench pipeline``'s figures: real-time factor with and without start-up, by wall and CPU time."""

import pytest

from evsort.app.bench.sorting_cli import _rtf


def test_real_time_factor_with_and_without_start_up():
    # 10 s of stream; the process took 5 s, of which the recording's task 4 s; 4.5 CPU s in all
    r = _rtf(10.0, {"wall_s": 5.0, "cpu_s": 4.5, "summary": {"wall_s": 4.0}})
    assert r["real_time_factor"] == pytest.approx(2.0)
    assert r["real_time_factor_no_startup"] == pytest.approx(2.5)
    assert r["startup_s"] == pytest.approx(1.0)
    assert r["real_time_factor_cpu"] == pytest.approx(10.0 / 4.5)


def test_a_run_without_figures_gives_none_rather_than_dividing_by_zero():
    r = _rtf(10.0, {"wall_s": 5.0, "cpu_s": None, "summary": {}})
    assert r["real_time_factor_no_startup"] is None and r["real_time_factor_cpu"] is None
