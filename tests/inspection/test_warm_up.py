"""The runner's warm-up: one synthetic sample through the object and classifier stages that opt in
(``warm_up_sample``) before the first packet, never reaching the sorters, the sinks, or a stage that keeps state;
a stage that raises on it is skipped."""

from __future__ import annotations

import numpy as np

from evsort.inspection.events import Events
from evsort.inspection.objects import Decision
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.runner import Runner
from evsort.inspection.stages import ClassifierStage, ObjectStage
from evsort.inspection.warm_up import DEFAULT_ROI, synthetic_sample, warm_up_object_stages

SEEN: list = []


class RecordObjects(ObjectStage):
    name = "rec_objects"
    summary = "Records the samples it sees."
    warm_up_sample = True

    def process(self, sample):
        SEEN.append(("object", sample.source, sample.roi_size, sample.n_events))
        return sample


class RecordClassifier(ClassifierStage):
    name = "rec_classifier"
    summary = "Records the samples it decides."
    warm_up_sample = True

    def process(self, sample):
        SEEN.append(("classifier", sample.source))
        return Decision(sample.object_id, "x", 1.0)


class FailOnWarmUp(ClassifierStage):
    name = "fail_on_warm_up"
    summary = "Raises on the synthetic sample."
    warm_up_sample = True

    def process(self, sample):
        if sample.source == "(warm-up)":
            raise RuntimeError("not a real object")
        SEEN.append(("classifier", sample.source))
        return Decision(sample.object_id, "x", 1.0)


class NumberObjects(ObjectStage):
    """A third-party-style stage that keeps state across samples: it numbers the objects it has seen."""

    name = "number_objects"
    summary = "Numbers the samples in the order seen (state kept across samples)."

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        self.seen: list[tuple[int, str | None]] = []

    def process(self, sample):
        self.seen.append((sample.object_id, sample.source))
        sample.features["number"] = len(self.seen)
        return sample


class RunningMeanClassifier(ClassifierStage):
    """A stateful classifier: labels by the running mean of the event counts seen so far."""

    name = "running_mean"
    summary = "Labels a sample 'big' when it has more events than the mean so far (state kept across samples)."

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        self.counts: list[int] = []

    def process(self, sample):
        self.counts.append(sample.n_events)
        big = sample.n_events > sum(self.counts) / len(self.counts)
        return Decision(sample.object_id, "big" if big else "small", 1.0)


def _pipe(toy_registry, classifier: str, objects: tuple[str, ...] = ("rec_objects",)) -> Pipeline:
    for cls in (RecordObjects, RecordClassifier, FailOnWarmUp, NumberObjects, RunningMeanClassifier):
        toy_registry.register(cls)
    p = Pipeline(registry=toy_registry)
    for use in ("toy_tracker", *objects, classifier, "toy_collect"):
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


def test_stateful_stages_that_do_not_opt_in_never_see_the_synthetic_sample(toy_registry):
    SEEN.clear()
    p = _pipe(toy_registry, "running_mean", objects=("number_objects", "rec_objects"))
    results = list(Runner(p).run(_events()))
    numbered = p.steps[p.index("number_objects")].stage.seen
    decided = [d for r in results for d in r.decisions]
    assert numbered and all(src != "(warm-up)" for _, src in numbered)
    assert [oid for oid, _ in numbered] == [d.object_id for d in decided]  # every real object once, nothing else
    assert len(p.steps[p.index("running_mean")].stage.counts) == len(decided)
    # the opted-in stage behind the stateful one still gets the synthetic sample, unnumbered
    assert SEEN[0] == ("object", "(warm-up)", DEFAULT_ROI, 4000)
    assert len([s for s in SEEN if s[1] == "(warm-up)"]) == 1


def test_the_report_names_the_stages_called_and_those_not_opted_in(toy_registry):
    p = _pipe(toy_registry, "running_mean", objects=("number_objects", "rec_objects"))
    done = warm_up_object_stages(p.enabled_steps(), (20, 10))
    assert done.called == ["rec_objects"] and done.not_opted_in == ["number_objects", "running_mean"]


def test_the_built_in_classifiers_opt_in_and_the_protocol_default_is_out():
    from evsort.inspection.stages import Stage
    from evsort.plugins.classifiers.stages import HatsSvmStage, ModelClassifierStage, ResNet18Stage
    from evsort.plugins.sorting.truth_label import TruthLabel

    assert Stage.warm_up_sample is False and ObjectStage.warm_up_sample is False
    assert ModelClassifierStage.warm_up_sample and HatsSvmStage.warm_up_sample and ResNet18Stage.warm_up_sample
    assert TruthLabel.warm_up_sample is False  # it looks objects up in a truth file by recording


def test_the_synthetic_sample_is_a_disc_in_the_middle_of_the_roi():
    s = synthetic_sample(60, (346, 260), t0_us=1000)
    ev = s.events
    assert (ev.width, ev.height, len(ev)) == (60, 60, 4000)
    assert np.all(np.hypot(ev.x.astype(int) - 30, ev.y.astype(int) - 30) <= 15 + 1.5) and np.all(np.diff(ev.t) >= 0)
    assert ev.t[0] >= 1000 and ev.t[-1] < 21000 and set(np.unique(ev.p)) == {-1, 1}
    assert s.track[0, 1:3].tolist() == [173.0, 130.0]


def test_the_built_in_windows_and_representations_opt_in_and_reach_the_classifier():
    """A built-in window + representation + classifier chain: the sample passes through every stage of it."""
    from evsort.inspection.pipeline import Pipeline
    from evsort.inspection.stages import StageKind
    from evsort.plugins.representations.stages import RepresentationStage
    from evsort.plugins.windows.stages import ContrastWindow, FullWindow, RandomWindow

    assert ContrastWindow.warm_up_sample and RandomWindow.warm_up_sample and FullWindow.warm_up_sample
    assert RepresentationStage.warm_up_sample
    pipe = Pipeline.load("freefall")
    steps = pipe.enabled_steps()
    kinds = [s.kind for s in steps]
    objects = [s.id for s in steps[kinds.index(StageKind.TRACKER) + 1:] if s.kind is StageKind.OBJECT]
    done = warm_up_object_stages(steps, (346, 260))
    assert not set(objects) & set(done.not_opted_in)
    assert set(objects) <= set(done.called)
