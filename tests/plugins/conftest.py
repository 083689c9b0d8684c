"""Toy stages for the sorting and sink tests: an object handed off at a known time and updated after."""

from types import SimpleNamespace

import numpy as np
import pytest

from evsort.inspection.events import Events
from evsort.inspection.objects import Decision, ObjectSample, ObjectUpdate, TrackState
from evsort.inspection.stages import ClassifierStage, SinkStage, TrackerStage

W, H = 346, 260
T0, T_HANDOFF, V1 = 10_000, 40_000, 4.0  # px/ms before the hand-off
X_HANDOFF = 50.0 + V1 * (T_HANDOFF - T0) / 1000  # 170 px
V2 = 5.0  # px/ms after it (the scripted tracker's updates)


def handoff_sample(object_id: int = 1) -> ObjectSample:
    """An object tracked from T0 to T_HANDOFF at V1 along y = 100, ±5 px long (events at the ROI's centre)."""
    rng = np.random.default_rng(0)
    n = 200
    ev = Events(np.sort(rng.integers(T0, T_HANDOFF, n)), 45 + rng.integers(-5, 6, n), np.full(n, 45),
                np.ones(n, np.int8), 90, 90)
    t = np.arange(T0, T_HANDOFF + 1, 500, dtype=np.float64)
    x = 50.0 + V1 * (t - T0) / 1000
    track = np.column_stack([t, x, np.full_like(t, 100.0), np.full_like(t, V1), np.zeros_like(t)])
    return ObjectSample(object_id, 90, ev, T0, T_HANDOFF, track, fully_visible_us=(T0, T_HANDOFF), source="rec")


class ScriptedTracker(TrackerStage):
    """Hands off the sample at the hand-off packet, then publishes the object at 5 px/ms while it is in view."""

    name = "scripted_tracker"
    summary = "test"

    def process(self, packet):
        t = packet.t_end
        if t == T_HANDOFF + 500:
            return [handoff_sample()]
        x = X_HANDOFF + V2 * (t - T_HANDOFF) / 1000
        if t > T_HANDOFF + 500 and x < 335 and self.context.updates.wanted:
            self.context.updates.publish(ObjectUpdate(TrackState(1, float(t), x, 100.0, V2, 0.0)))
        return []


class AllBad(ClassifierStage):
    name = "all_bad"
    summary = "test"

    def process(self, sample):
        return Decision(sample.object_id, "bad", 0.9)


class Collect(SinkStage):
    name = "collect"
    summary = "test"

    def setup(self, context):
        super().setup(context)
        self.seen = []

    def process(self, item):
        self.seen.append(item)


@pytest.fixture
def handoff_toys():
    """The toy stages and a stream of events to drive them (one event per 100 µs up to 120 ms)."""

    def events():
        t = np.arange(T0, 120_000, 100, dtype=np.int64)
        return Events(t, np.full(t.size, 10), np.full(t.size, 10), np.ones(t.size, np.int8), W, H)

    return SimpleNamespace(ScriptedTracker=ScriptedTracker, AllBad=AllBad, Collect=Collect, events=events)
