"""``truth_label``: a classifier that reads the answer from the simulator's ground truth.

It labels each object with the class of the truth object whose true centre it
follows (median distance over the object's track). Use it to see what the
sorter does with perfect classification — the valve timing, the late objects,
the nozzle choice — apart from any model's mistakes, and as the stand-in
classifier of the sorting tests. It needs the recording's ``.truth.json``:
given, or found beside the recording (``NAME.truth.json`` for ``NAME.aedat4``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from evsort.inspection.errors import ConfigError
from evsort.inspection.objects import Decision, ObjectSample
from evsort.inspection.sorting import extrapolate
from evsort.inspection.sorting_sim import load_truth, true_state
from evsort.inspection.stages import ClassifierStage, StageConfig, StreamContext
from pydantic import Field

__all__ = ["TruthLabel", "truth_beside"]


def truth_beside(recording: str | Path) -> Path:
    """``NAME.truth.json`` beside ``NAME.<ext>``."""
    p = Path(recording)
    return p.with_name(p.name.split(".")[0] + ".truth.json")


class TruthLabelConfig(StageConfig):
    truth: str | None = Field(None, description="Ground-truth file (default: NAME.truth.json beside the recording)",
                              json_schema_extra={"path": True})
    gate_px: float = Field(20.0, gt=0, description="Largest median distance to a truth object", json_schema_extra={"unit": "px"})


class TruthLabel(ClassifierStage):
    """Labels objects from the simulator's ground truth (perfect classification, for testing sorting)."""

    name = "truth_label"
    summary = "Label objects from the recording's ground truth (perfect classifier for sorting tests)"
    Config = TruthLabelConfig

    def setup(self, context: StreamContext) -> None:
        super().setup(context)
        path = self.config.truth or (truth_beside(context.source) if context.source else None)
        if path is None:
            raise ConfigError("truth_label.truth: no truth file given and the stream has no file name to find one beside")
        if not Path(path).exists():
            raise ConfigError(f"truth_label.truth: {path} does not exist")
        truth = load_truth(path)
        self._labels = [o["label"] for o in truth["objects"]]
        self._states = [true_state(o) for o in truth["objects"]]

    def process(self, sample: ObjectSample) -> Decision:
        tr = sample.track
        best, best_d = None, np.inf
        for label, st in zip(self._labels, self._states):
            x, y = extrapolate(st, tr[:, 0])
            d = float(np.median(np.hypot(tr[:, 1] - x, tr[:, 2] - y))) if tr.shape[0] else np.inf
            if d < best_d:
                best, best_d = label, d
        if best is None or best_d > self.config.gate_px:
            return Decision(sample.object_id, None, 0.0, source=sample.source)
        return Decision(sample.object_id, best, 1.0, {best: 1.0}, source=sample.source)
