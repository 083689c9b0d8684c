"""The runner's warm-up: one synthetic sample through the object and classifier stages before the first
packet, never reaching the sorters and sinks; a stage that raises on it is skipped."""

from __future__ import annotations

import numpy as np

from evsort.inspection.events import Events
from evsort.inspection.objects import Decision
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.runner import Runner
from evsort.inspection.stages import ClassifierStage, ObjectStage
from evsort.inspection.warm_up import DEFAULT_ROI, synthetic_sample

SEEN: list = []


class RecordObjects(ObjectStage):
    name = "rec_objects"
    summary = "Records the samples it sees."

    def process(self, sample):
        SEEN.append(("object", sample.source, sample.roi_size, sample.n_events))
        return sample


class RecordClassifier(ClassifierStage):
    name = "rec_classifier"
    summary = "Records the samples it decides."

    def process(self, sample):
        SEEN.append(("classifier", sample.source))
        return Decision(sample.object_id, "x", 1.0)


class FailOnWarmUp(ClassifierStage):
    name = "fail_on_warm_up"
    summary = "Raises on the synthetic sample."

    def process(self, sample):
        if sample.source == "(warm-up)":
            raise RuntimeError("not a real object")
        SEEN.append(("classifier", sample.source))
        return Decision(sample.object_id, "x", 1.0)


def _pipe(toy_registry, classifier: str) -> Pipeline:
    for cls in (RecordObjects, RecordClassifier, FailOnWarmUp):
        toy_registry.register(cls)
    p = Pipeline(registry=toy_registry)
    for use in ("toy_tracker", "rec_objects", classifier, "toy_collect"):
        p.append(use, {})
    p.settings.packet_us = 500
    return p


def _events() -> Events:
    t = np.arange(0, 3000, 100, dtype=np.int64)
    return Events(t, np.full(t.size, 3), np.full(t.size, 4), np.ones(t.size), 20, 10)


def test_the_object_and_classifier_stages_see_one_synthetic_sample_first_and_the_sink_never(toy_registry):
    SEEN.clear()
    p = _pipe(toy_registry, "rec_classifier")
    runner = Runner(p)
    results = list(runner.run(_events()))
    assert SEEN[0] == ("object", "(warm-up)", DEFAULT_ROI, 4000) and SEEN[1] == ("classifier", "(warm-up)")
    assert all(s[1] != "(warm-up)" for s in SEEN[2:]) and len(SEEN) > 2
    decided = [d for r in results for d in r.decisions]
    assert len(decided) == (len(SEEN) - 2) // 2
    collected = p.steps[p.index("toy_collect")].stage.items
    assert collected and all(d.object_id != 0 or d.label == "x" for d in collected)
    assert runner.stats.preload_s > 0


def test_without_warm_up_only_real_samples_are_seen(toy_registry):
    SEEN.clear()
    list(Runner(_pipe(toy_registry, "rec_classifier"), warm_up=False).run(_events()))
    assert SEEN and all(s[1] != "(warm-up)" for s in SEEN)


def test_a_stage_that_raises_on_the_synthetic_sample_is_skipped(toy_registry):
    SEEN.clear()
    results = list(Runner(_pipe(toy_registry, "fail_on_warm_up")).run(_events()))
    assert SEEN[0][1] == "(warm-up)" and [s for s in SEEN if s[0] == "classifier"]
    assert [d for r in results for d in r.decisions]


def test_the_synthetic_sample_is_a_disc_in_the_middle_of_the_roi():
    s = synthetic_sample(60, (346, 260), t0_us=1000)
    ev = s.events
    assert (ev.width, ev.height, len(ev)) == (60, 60, 4000)
    assert np.all(np.hypot(ev.x.astype(int) - 30, ev.y.astype(int) - 30) <= 15 + 1.5) and np.all(np.diff(ev.t) >= 0)
    assert ev.t[0] >= 1000 and ev.t[-1] < 21000 and set(np.unique(ev.p)) == {-1, 1}
    assert s.track[0, 1:3].tolist() == [173.0, 130.0]
