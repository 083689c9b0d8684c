"""The eject sorter refines the valve time from the tracker's later states (hand-made tracks, known crossings)."""

import pytest

from evsort.inspection.clock import StreamClock
from evsort.inspection.objects import Decision, ObjectSummary, ObjectUpdate, TrackState
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.runner import Runner
from evsort.inspection.stages import StreamContext
from evsort.plugins.sorting.eject import EjectSorter

from ..conftest import T_HANDOFF, V1, X_HANDOFF, H, W, handoff_sample

LINE = ((446.0, 0.0), (446.0, 260.0))


def _sorter(**params):
    s = EjectSorter({"line": LINE, "eject_classes": ["bad"], "valve_delay_us": 2000, **params})
    clock = StreamClock()
    ctx = StreamContext(W, H, clock=clock)
    s.setup(ctx)
    return s, ctx, clock


def _decide(s, clock):
    clock.tick(T_HANDOFF + 500, 1_000)
    return s.process(Decision(1, "bad", 0.9, object=ObjectSummary.from_sample(handoff_sample())))


def _updates(ctx, clock, v, until_x=335.0, t_from=T_HANDOFF + 500, x0=X_HANDOFF):
    """The object at speed ``v`` after the hand-off, one update per 500 µs packet while x < ``until_x``."""
    t = t_from
    while True:
        x = x0 + v * (t - T_HANDOFF) / 1000
        if x >= until_x:
            return
        clock.tick(t, 1_000 + t)
        ctx.updates.publish(ObjectUpdate(TrackState(1, float(t), x, 100.0, v, 0.0)))
        t += 500


def test_first_decision_follows_the_track_fitted_so_far():
    s, ctx, clock = _sorter()
    d = _decide(s, clock)
    assert d.action == "eject" and d.revision == 0
    assert d.cross_t_us == pytest.approx(T_HANDOFF + (446 - X_HANDOFF) / V1 * 1000, abs=0.5)  # 109 000
    assert d.extra["cross_t0_us"] == d.cross_t_us and d.extra["eject_t0_us"] == d.actuate_at_us


def test_a_faster_object_gets_a_refined_firing_time_before_its_valve_opens():
    s, ctx, clock = _sorter(refine_window_us=5000)
    first = _decide(s, clock)
    _updates(ctx, clock, 5.0)
    revs = s.take_revisions()
    assert revs, "the new speed must revise the crossing"
    true_cross = T_HANDOFF + (446 - X_HANDOFF) / 5.0 * 1000  # 95 200
    last = revs[-1]
    assert last.cross_t_us == pytest.approx(true_cross, abs=1.0)
    assert last.actuate_at_us == round(true_cross - 2000)
    assert [r.revision for r in revs] == list(range(1, len(revs) + 1))
    for r in revs:
        assert r.t_decision_us < r.actuate_at_us  # each correction comes before the valve is due
        assert r.extra["cross_t0_us"] == first.cross_t_us and r.extra["eject_t0_us"] == first.actuate_at_us
        assert r.object_id == 1 and r.action == "eject" and r.object.state.vx_px_per_ms == pytest.approx(5.0, 0.2)
    assert first.revision == 0 and first.cross_t_us == pytest.approx(109_000, abs=0.5)  # the first stays as it was
    assert s.take_revisions() == []


def test_the_same_motion_revises_nothing():
    s, ctx, clock = _sorter()
    _decide(s, clock)
    _updates(ctx, clock, V1)
    assert s.take_revisions() == []


def test_states_of_an_object_leaving_the_view_are_not_used():
    s, ctx, clock = _sorter(refine_window_us=5000)
    _decide(s, clock)
    # the centre is already within half the object (5 px) + the margin (5 px) of the right edge
    t = T_HANDOFF + 500
    clock.tick(t, 2_000)
    ctx.updates.publish(ObjectUpdate(TrackState(1, float(t), 338.0, 100.0, 1.0, 0.0)))
    assert s.take_revisions() == []
    assert 1 not in s._pending  # refinement has stopped for good
    _updates(ctx, clock, 5.0, t_from=t + 500)
    assert s.take_revisions() == []


def test_nothing_is_revised_once_the_valve_is_due():
    s, ctx, clock = _sorter(refine_window_us=5000)
    d = _decide(s, clock)
    late_t = d.actuate_at_us
    clock.tick(late_t, 3_000)
    ctx.updates.publish(ObjectUpdate(TrackState(1, float(late_t), 200.0, 100.0, 9.0, 0.0)))
    assert s.take_revisions() == []


def test_refine_off_keeps_the_first_decision():
    s, ctx, clock = _sorter(refine=False, refine_window_us=5000)
    _decide(s, clock)
    _updates(ctx, clock, 5.0)
    assert s.take_revisions() == []


# ---- through the runner: revisions reach the stages after the sorter and PacketResult.revisions -----------------


def _run_scripted(handoff_toys, classifier):
    """The scripted tracker, ``classifier`` and a refining sorter through the runner: decisions, revisions, sink."""
    pipe = Pipeline()
    pipe.append(handoff_toys.ScriptedTracker())
    pipe.append(classifier)
    pipe.append(EjectSorter({"line": LINE, "eject_classes": ["bad"], "refine_window_us": 5000}), id="eject")
    sink = handoff_toys.Collect()
    pipe.append(sink)
    decisions, revisions = [], []
    for res in Runner(pipe).run([handoff_toys.events()]):
        decisions += res.decisions
        revisions += res.revisions
    return decisions, revisions, sink


def test_the_runner_hands_revisions_to_the_sinks_and_yields_them(handoff_toys):
    decisions, revisions, sink = _run_scripted(handoff_toys, handoff_toys.AllBad())
    assert len(decisions) == 1 and decisions[0].revision == 0
    assert revisions and revisions[-1].cross_t_us == pytest.approx(95_200, abs=1.0)
    # the runner measures the object's half length after the decision (the refinement reads it from the next
    # packet on): the same value as a summary built in one go
    assert decisions[0].object.half_extent_px == ObjectSummary.from_sample(handoff_sample()).half_extent_px == 5.0
    assert [d.revision for d in sink.seen] == [0, *range(1, len(revisions) + 1)]


# ---- passing objects: the crossing of the latest state, told once when refinement ends --------------------------


def _pass_decision(s, clock):
    clock.tick(T_HANDOFF + 500, 1_000)
    return s.process(Decision(1, "good", 0.9, object=ObjectSummary.from_sample(handoff_sample())))


def _leave(ctx, clock, t):
    """The centre within the object's half length + margin of the right edge: refinement ends."""
    clock.tick(t, 1_000 + t)
    ctx.updates.publish(ObjectUpdate(TrackState(1, float(t), 338.0, 100.0, 5.0, 0.0)))


def test_a_passing_object_gets_the_crossing_of_its_latest_state_when_it_leaves_the_view():
    s, ctx, clock = _sorter(refine_window_us=5000)
    first = _pass_decision(s, clock)
    assert first.action == "pass" and first.actuate_at_us is None
    assert first.cross_t_us == pytest.approx(109_000, abs=0.5)  # from the track before the hand-off (4 px/ms)
    _updates(ctx, clock, 5.0)  # the known trajectory after the hand-off: 5 px/ms along y = 100
    assert s.take_revisions() == []  # nothing told while it is still being refined
    _leave(ctx, clock, T_HANDOFF + 33_500)
    revs = s.take_revisions()
    assert len(revs) == 1
    r = revs[0]
    true_cross = T_HANDOFF + (446 - X_HANDOFF) / 5.0 * 1000  # 95 200
    assert r.revision == 1 and r.action == "pass" and r.actuate_at_us is None and r.nozzle is None
    assert r.cross_t_us == pytest.approx(true_cross, abs=1.0)
    assert r.cross_x_px == pytest.approx(446.0, abs=1e-6) and r.cross_y_px == pytest.approx(100.0, abs=1e-6)
    assert r.object.state.vx_px_per_ms == pytest.approx(5.0, abs=1e-6)
    assert r.extra["cross_t0_us"] == first.cross_t_us and first.revision == 0
    assert 1 not in s._pending and s.take_revisions() == []


def test_a_passing_object_on_its_predicted_path_is_not_revised():
    s, ctx, clock = _sorter(refine_window_us=5000)
    _pass_decision(s, clock)
    _updates(ctx, clock, V1)
    _leave(ctx, clock, T_HANDOFF + 42_000)
    assert s.take_revisions() == []


def test_a_passing_object_is_told_when_its_latest_crossing_comes_or_the_stream_ends():
    s, ctx, clock = _sorter(refine_window_us=5000)
    _pass_decision(s, clock)
    _updates(ctx, clock, 5.0, until_x=300.0)  # the tracker then says nothing more
    clock.tick(95_000, 2_000_000)
    assert s.take_revisions() == []  # 95 200 not reached yet
    clock.tick(95_500, 2_000_500)
    (r,) = s.take_revisions()
    assert r.cross_t_us == pytest.approx(95_200, abs=1.0) and r.t_decision_us == 95_500
    s2, ctx2, clock2 = _sorter(refine_window_us=5000)
    _pass_decision(s2, clock2)
    _updates(ctx2, clock2, 5.0, until_x=300.0)
    assert s2.finish() == []
    (r2,) = s2.take_revisions()
    assert r2.cross_t_us == pytest.approx(95_200, abs=1.0)


def test_the_runner_yields_a_passing_objects_revision(handoff_toys):
    class AllGood(handoff_toys.AllBad):
        name = "all_good"

        def process(self, sample):
            return Decision(sample.object_id, "good", 0.9)

    decisions, revisions, sink = _run_scripted(handoff_toys, AllGood())
    assert [d.action for d in decisions] == ["pass"] and decisions[0].cross_t_us == pytest.approx(109_000, abs=0.5)
    assert len(revisions) == 1 and revisions[0].cross_t_us == pytest.approx(95_200, abs=1.0)
    assert revisions[0].t_decision_us <= 96_000  # told at the packet its refined crossing comes in
    assert [d.revision for d in sink.seen] == [0, 1]
    # the stream ends before the crossing: the revision comes with the end-of-stream results, before the sink closes
    pipe2 = Pipeline()
    pipe2.append(handoff_toys.ScriptedTracker())
    pipe2.append(AllGood())
    pipe2.append(EjectSorter({"line": LINE, "eject_classes": ["bad"], "refine_window_us": 5000}), id="eject")
    sink2 = handoff_toys.Collect()
    pipe2.append(sink2)
    ev = handoff_toys.events()
    results = list(Runner(pipe2).run([ev.time_slice(int(ev.t[0]), 80_000)]))
    finals = [r for res in results if res.final for r in res.revisions]
    assert len(finals) == 1 and finals[0].cross_t_us == pytest.approx(95_200, abs=1.0)
    assert [d.revision for d in sink2.seen] == [0, 1]
