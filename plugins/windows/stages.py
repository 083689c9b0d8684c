"""Window stages (object → object): set ``sample.window_us`` for the representation stages after them."""

from __future__ import annotations

import numpy as np

from evsort.inspection.objects import ObjectSample
from evsort.inspection.stages import Field, ObjectStage, StageConfig

from .functional import cbw, full_window, random_window

__all__ = ["WINDOW_SPEC_KEY", "ContrastWindow", "FullWindow", "RandomWindow", "record_window"]

#: ``sample.features[WINDOW_SPEC_KEY]``: how the current ``window_us`` was chosen, ``{"spec": ..., "window_us": ...}``.
#: ``spec`` is written like a model's input window (:mod:`evsort.plugins.classifiers.inputs`), so a classifier
#: after the window stage can take the window instead of searching it again.
WINDOW_SPEC_KEY = "window_spec"


def record_window(sample: ObjectSample, window: tuple[int, int], spec: dict) -> None:
    """Set ``sample.window_us`` and note how it was chosen (kept only while ``window_us`` stays this window)."""
    sample.window_us = (int(window[0]), int(window[1]))
    sample.features[WINDOW_SPEC_KEY] = {"spec": dict(spec), "window_us": sample.window_us}


class CbwConfig(StageConfig):
    window_us: int = Field(2500, ge=1, le=10_000_000, description="Window length T (paper: 2500 balls, 1500 beans).",
                           json_schema_extra={"unit": "us"})
    n_intervals: int = Field(1, ge=1, le=1000,
                             description="N equal intervals of the span, one best window each (paper: 1).")
    rho: int = Field(1, ge=0, le=16, description="Neighbourhood radius of the opposite-polarity test (paper: 1).",
                     json_schema_extra={"unit": "px"})
    step_us: int = Field(50, ge=1, le=1_000_000, description="Slide step of the window.",
                         json_schema_extra={"unit": "us"})
    keep_curve: bool = Field(True, description="Keep the contrast curve in sample.features['cbw'] (plots, GUI).")


class ContrastWindow(ObjectStage):
    """Contrast-based windowing (the paper's §3.3): the window of length T with the most contrasted events.

    Searches the sample's fully-visible span (else its events' span), cut into N
    equal intervals; in each, a window slides by ``step_us`` and its contrast is the
    number of its events with an opposite-polarity event within ``rho`` pixels in
    the same window. ``window_us`` becomes the best window over all intervals; with
    ``keep_curve`` the :class:`~evsort.plugins.windows.functional.CBWResult` (every
    interval's window and contrast curve) goes to ``sample.features["cbw"]``.
    """

    name = "cbw"
    summary = "Contrast-based windowing: pick the window of length T with the most ON/OFF-contrasted events."
    Config = CbwConfig
    warm_up_sample = True  # keeps nothing between samples

    def process(self, sample: ObjectSample) -> ObjectSample:
        c = self.config
        res = cbw(sample, window_us=c.window_us, n_intervals=c.n_intervals, rho=c.rho, step_us=c.step_us)
        record_window(sample, res.best, {"kind": "cbw", "length_us": c.window_us, "intervals": c.n_intervals,
                                         "rho": c.rho, "step_us": c.step_us})
        if c.keep_curve:
            sample.features[self.name] = res
        return sample


class RandomWindowConfig(StageConfig):
    window_us: int = Field(2500, ge=1, le=10_000_000, description="Window length (same T as CBW for the baseline).",
                           json_schema_extra={"unit": "us"})
    seed: int = Field(0, ge=0, description="Seed; each sample's window depends only on it and the object id.")


class RandomWindow(ObjectStage):
    """A window of length T at a random place in the fully-visible span: the paper's baseline for CBW.

    Reproducible: the start is drawn from a generator seeded with ``(seed, object_id)``,
    so a sample gets the same window whatever order samples come in.
    """

    name = "random_window"
    summary = "Random window of length T inside the fully-visible span (the CBW paper's baseline), seeded."
    Config = RandomWindowConfig
    warm_up_sample = True  # keeps nothing between samples

    def process(self, sample: ObjectSample) -> ObjectSample:
        rng = np.random.default_rng([int(self.config.seed), int(sample.object_id) & 0xFFFFFFFF])
        # seeded by (seed, object id), not like a model's random window (which also hashes the source): another kind
        record_window(sample, random_window(sample, window_us=self.config.window_us, seed=rng),
                      {"kind": "random_window", "length_us": self.config.window_us, "seed": self.config.seed})
        return sample


class FullWindow(ObjectStage):
    """The whole fully-visible span (else the events' span) as the window."""

    name = "full_window"
    summary = "Window = the sample's whole fully-visible span."
    warm_up_sample = True

    def process(self, sample: ObjectSample) -> ObjectSample:
        record_window(sample, full_window(sample), {"kind": "full"})
        return sample
