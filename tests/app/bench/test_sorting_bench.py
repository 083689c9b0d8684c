"""``evsort bench pipeline``'s figures: real-time factor with and without start-up, by wall and CPU time."""

import sys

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


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="peak RSS from getrusage in kB")
def test_classify_peaks_at_most_1_1x_higher_on_the_demo_played_ten_times(tmp_path):
    # the `memory-10x` row of `evsort bench pipeline`: the whole process, start-up included; with 1 Mi-event
    # AEDAT4 chunks the demo (0.75 M events) stayed below one chunk and peaked 190 -> 217 MiB (1.14x)
    from evsort.app.bench.sorting_cli import classify_process, repeated_recording
    from evsort.datasets import demo

    long = repeated_recording(demo.path("conveyor"), tmp_path / "conveyor_x10.aedat4", 10)
    model = demo.model_path("conveyor")
    one = classify_process([demo.path("conveyor")], "conveyor", model, tmp_path / "m1.csv")
    ten = classify_process([long], "conveyor", model, tmp_path / "m10.csv")
    assert ten["summary"]["objects"] >= 9 * one["summary"]["objects"]
    assert ten["peak_mib"] <= 1.1 * one["peak_mib"], f"{one['peak_mib']:.1f} -> {ten['peak_mib']:.1f} MiB"
