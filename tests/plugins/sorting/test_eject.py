"""The eject sorter: actions, valve timing, nozzles, late objects, the unsure policy and both latencies."""

import pytest
from evsort.inspection.clock import StreamClock
from evsort.inspection.errors import ConfigError
from evsort.inspection.objects import Decision, ObjectSummary, TrackState
from evsort.inspection.stages import StreamContext
from evsort.plugins.sorting.eject import EjectSorter

LINE = ((446.0, 0.0), (446.0, 260.0))


def _decision(label="bad", confidence=0.9, x=300.0, y=100.0, vx=4.0, t=50_000.0, window_end=52_000):
    st = TrackState(1, t, x, y, vx, 0.0)
    obj = ObjectSummary(1, "rec", 10_000, window_end, None, 500, st)
    return Decision(1, label, confidence, object=obj)


def _sorter(now_us=None, **params):
    s = EjectSorter({"line": LINE, "eject_classes": ["bad"], "valve_delay_us": 2000, "pulse_us": 3000,
                     "nozzles": 26, "nozzle_pitch": 10.0, "nozzle_offset": 5.0, **params})
    clock = StreamClock()
    if now_us is not None:
        clock.tick(51_000, 1_000)
        clock.tick(52_500, 2_000)  # holds the window's end (52 000)
        clock.tick(now_us, 3_000)
    s.setup(StreamContext(346, 260, clock=clock))
    return s


def test_ejects_with_the_valve_opened_its_delay_before_the_crossing():
    d = _sorter(53_000).process(_decision())
    assert d.action == "eject"
    assert d.cross_t_us == pytest.approx(50_000 + 36_500)
    assert d.actuate_at_us == 50_000 + 36_500 - 2000
    assert d.extra["valve_close_us"] == d.actuate_at_us + 3000
    assert d.nozzles == (10,) and d.nozzle == 10  # y = 100: nozzle 10 covers [100, 110)
    assert d.t_decision_us == 53_000
    assert d.stream_latency_us == 1000.0
    assert d.processing_latency_us is not None and d.processing_latency_us > 0


def test_other_classes_pass_with_a_crossing_but_no_valve():
    d = _sorter(53_000).process(_decision(label="good"))
    assert d.action == "pass"
    assert d.cross_t_us is not None
    assert d.actuate_at_us is None and d.nozzles == ()


def test_a_valve_that_would_have_to_open_before_the_decision_is_late():
    # crossing at 86.5 ms, valve at 84.5 ms: a decision at 85 ms is too late for it
    d = _sorter(85_000).process(_decision())
    assert d.action == "late"
    assert d.extra["intended"] == "eject"
    assert d.actuate_at_us == 84_500  # still reported, so the miss can be traced


def test_a_pass_object_is_late_only_once_it_crossed():
    assert _sorter(85_000).process(_decision(label="good")).action == "pass"
    assert _sorter(87_000).process(_decision(label="good")).action == "late"


@pytest.mark.parametrize("policy, action", [("eject", "eject"), ("pass", "pass"), ("bin", "unsure")])
def test_unsure_policy(policy, action):
    s = _sorter(53_000, min_confidence=0.8, unsure=policy)
    d = s.process(_decision(label="good", confidence=0.5))
    assert d.action == action
    assert (d.actuate_at_us is not None) == (action in ("eject", "unsure"))
    # no label (the classifier's own unsure) is unsure whatever the confidence
    assert s.process(_decision(label=None, confidence=1.0)).action == action


def test_objects_moving_away_and_off_the_bar():
    assert _sorter(53_000).process(_decision(vx=-4.0)).action == "no_crossing"
    assert _sorter(53_000, nozzles=5).process(_decision(y=200.0)).action == "off_bar"


def test_object_width_fires_neighbouring_nozzles_and_millimetres_scale():
    d = _sorter(53_000, object_width=20.0).process(_decision(y=100.0))
    assert d.nozzles == (9, 10)  # [90, 110]
    mm = _sorter(53_000, units="mm", px_per_mm=2.0, line=((223.0, 0.0), (223.0, 130.0)), nozzle_pitch=5.0,
                 nozzle_offset=2.5)
    d = mm.process(_decision())
    assert d.cross_x_px == pytest.approx(446.0)
    assert d.nozzle == 10


def test_without_a_runner_the_decision_time_is_the_window_end():
    s = EjectSorter({"line": LINE, "eject_classes": ["bad"]})
    d = s.process(_decision())
    assert d.t_decision_us == 52_000 and d.stream_latency_us == 0.0 and d.processing_latency_us is None


def test_the_line_needs_two_points():
    with pytest.raises(ConfigError, match="eject"):
        EjectSorter({"line": ((1.0, 2.0), (1.0, 2.0))})
