"""``Runner(perf=True)`` records where each decision's processing latency went (``RunStats.latency_parts``).

The stages below advance a fake clock by known amounts, so every part has a known answer.
"""

from __future__ import annotations

import numpy as np

from evsort.inspection.events import Events
from evsort.inspection.objects import Decision
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.runner import Runner
from evsort.inspection.stages import ClassifierStage, FilterStage, SorterStage, TrackerStage
from evsort.inspection.warm_up import synthetic_sample

NOW = [0]  # the fake clock, ns


def clock() -> int:
    return NOW[0]


class SlowFilter(FilterStage):
    name = "slow_filter"

    def process(self, packet):
        NOW[0] += 200
        return packet


class TwoPerPacket(TrackerStage):
    """Hands on two objects in the packet ending at 2000 µs; costs 3000 ns per packet."""

    name = "two_per_packet"

    def process(self, packet):
        NOW[0] += 3000
        if packet.t_end != 2000:
            return []
        return [_moving_sample(1), _moving_sample(2)]


def _moving_sample(oid: int):
    """The warm-up disc, moving right at 1 px/ms (so it has a half length along its motion)."""
    s = synthetic_sample(40, (100, 100))
    s.object_id = oid
    s.track = np.array([[t, 40.0 + t / 1000, 50.0, 1.0, 0.0] for t in (0.0, 10_000.0, 20_000.0)])
    s.fully_visible_us = (0, 20_000)
    return s


class FiveMicroseconds(ClassifierStage):
    name = "five_us"

    def process(self, sample):
        NOW[0] += 5000
        return Decision(sample.object_id, "x", 1.0)


class SevenHundredNs(SorterStage):
    name = "seven_hundred"

    def process(self, d):
        NOW[0] += 700
        d.processing_latency_us = 12.5
        return d


def _pipe() -> Pipeline:
    p = Pipeline()
    for stage, sid in ((SlowFilter(), "f"), (TwoPerPacket(), "t"), (FiveMicroseconds(), "c"), (SevenHundredNs(), "s")):
        p.append(stage, id=sid)
    p.settings.packet_us = 500
    return p


def _events() -> Events:
    t = np.arange(0, 3000, 50, dtype=np.int64)
    return Events(t, np.full(t.size, 3), np.full(t.size, 4), np.ones(t.size), 100, 100)


def test_each_part_of_each_decision_is_what_its_stage_spent():
    NOW[0] = 0
    runner = Runner(_pipe(), perf=True, perf_clock=clock, warm_up=False)
    runner.run_all(_events())
    first, second = runner.stats.latency_parts
    for parts, oid, earlier in ((first, 1, 0), (second, 2, 5700)):
        assert parts["object_id"] == oid and parts["processing_latency_us"] == 12.5
        assert parts["filters"] == 200 and parts["tracker"] == 3000 and parts["earlier"] == earlier
        assert parts["stage:c"] == 5000 and parts["stage:s"] == 700
        assert parts["summary"] == 0 and parts["gc"] == 0  # the fake clock does not move while the runner sums up


def test_without_perf_nothing_is_recorded_and_the_half_length_still_comes():
    runner = Runner(_pipe(), warm_up=False)
    decided = [d for r in runner.run(_events()) for d in r.decisions]
    assert runner.stats.latency_parts == []
    assert [d.object_id for d in decided] == [1, 2]
    # measured after the packet's decisions (not before them), the same as a summary built in one go
    from evsort.inspection.objects import ObjectSummary

    want = ObjectSummary.from_sample(_moving_sample(1)).half_extent_px
    assert 8.0 < want < 11.0  # the disc's radius is a quarter of the 40 px ROI
    assert all(d.object.half_extent_px == want for d in decided)
