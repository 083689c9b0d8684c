"""A first call of the per-object stages before the first packet, so that the first objects' latency is warm.

The first sample through a window, representation or classifier stage pays what a
warm run never does: the lazy imports of its helpers and numba's loading of their
cached kernels (the whole-process processing-latency p99 was 167–247 ms against
7–12 ms warm). :func:`warm_up_object_stages` passes one synthetic sample — a disc of
events in the middle of a tracker-sized ROI — through the enabled object stages
and the classifier, and throws the results away; the runner calls it at set-up, so
the cost counts as start-up.

Only object and classifier stages that opt in through the stage protocol
(:attr:`~evsort.inspection.stages.Stage.warm_up_sample`, built-in and third-party
stages alike) are called: by setting it a stage says that its ``process`` carries
nothing from one sample to the next. A stage that keeps state across samples
leaves it unset and never sees the sample (it passes on to the next stage
unchanged); the runner then loads its package's cached kernels instead
(:mod:`.numba_preload`). Sorters and sinks never see it. A stage that raises on
the synthetic sample (a model that expects another ROI, say) is skipped: its
first real sample then pays its start as before.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .events import Events
from .objects import ObjectSample
from .stages import StageKind

#: Events and span of the synthetic sample (about a small object's worth).
_EVENTS = 4000
_SPAN_US = 20_000
#: ROI side when the tracker does not say (its config has no ``roi_size``).
DEFAULT_ROI = 64


def synthetic_sample(roi_size: int, sensor_size: tuple[int, int], t0_us: int = 0) -> ObjectSample:
    """A disc of ON/OFF events a quarter of the ROI across, centred, over 20 ms; a still track."""
    rng = np.random.default_rng(0)
    r = roi_size / 4 * np.sqrt(rng.random(_EVENTS))
    a = rng.random(_EVENTS) * 2 * np.pi
    x = np.clip(roi_size / 2 + r * np.cos(a), 0, roi_size - 1).astype(np.int64)
    y = np.clip(roi_size / 2 + r * np.sin(a), 0, roi_size - 1).astype(np.int64)
    t = t0_us + np.sort(rng.integers(0, _SPAN_US, _EVENTS)).astype(np.int64)
    p = np.where(rng.random(_EVENTS) < 0.5, 1, -1)
    events = Events(t, x, y, p, roi_size, roi_size)
    cx, cy = sensor_size[0] / 2, sensor_size[1] / 2
    track = [[t0_us, cx, cy, 0.0, 0.0], [t0_us + _SPAN_US, cx, cy, 0.0, 0.0]]
    return ObjectSample(0, roi_size, events, int(t[0]), int(t[-1]), track, fully_visible_us=(int(t[0]), int(t[-1])),
                        source="(warm-up)", sensor_size=sensor_size)


@dataclass
class WarmUp:
    """What :func:`warm_up_object_stages` did: the ids of the stages called, and of those that did not opt in."""

    called: list[str] = field(default_factory=list)
    not_opted_in: list[str] = field(default_factory=list)


def warm_up_object_stages(steps, sensor_size: tuple[int, int]) -> WarmUp:
    """Pass the synthetic sample through the opted-in object stages and the first classifier after the tracker."""
    done = WarmUp()
    kinds = [s.kind for s in steps]
    if StageKind.TRACKER not in kinds:
        return done
    tracker = steps[kinds.index(StageKind.TRACKER)]
    roi = int(getattr(tracker.stage.config, "roi_size", DEFAULT_ROI) or DEFAULT_ROI)
    item = synthetic_sample(roi, sensor_size)
    for s in steps[kinds.index(StageKind.TRACKER) + 1 :]:
        if s.kind not in (StageKind.OBJECT, StageKind.CLASSIFIER):
            continue
        if not getattr(s.stage, "warm_up_sample", False):
            done.not_opted_in.append(s.id)
            if s.kind is StageKind.CLASSIFIER:
                break
            continue  # the next stage gets the sample as this one would have been given it
        try:
            out = s.stage.process(item)
        except Exception:  # noqa: BLE001 - best effort: the stage starts at its first real sample instead
            continue
        done.called.append(s.id)
        if s.kind is StageKind.CLASSIFIER or out is None:
            break
        item = out
    return done
