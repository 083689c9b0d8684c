"""The ``size_gate`` stage: small / ok / large from the object's measured extent.

A classifier-kind stage (sample → decision) rather than a sorter: a sorter sees
decisions, not events, and evsort's ``eject`` sorter already knows *when* and
*where* to fire (crossing time, nozzles, valve delay). The gate only says
*what* the object is; put ``eject`` after it with ``classes = ["small", "large"]``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from evsort.inspection.objects import Decision, ObjectSample
from evsort.inspection.stages import ClassifierStage, StageConfig

__all__ = ["SizeGate", "SizeGateConfig", "extent_px"]


def extent_px(sample: ObjectSample, measure: str = "length", spread: float = 90.0) -> float | None:
    """The object's extent in pixels, or None when it has too few events to say.

    The sample's events are relative to its region of interest, which follows the
    track, so the object stands still in them. Over the span in which the object
    was fully in view (the whole sample when the tracker gives none), the events
    are projected on their two principal axes (a bean lies at any angle); the
    extent along an axis is the distance between the ``(100 - spread) / 2`` and
    ``(100 + spread) / 2`` percentiles of the projections, so a few noise events
    far from the object do not widen it. ``length`` is the extent along the major
    axis, ``width`` along the minor one.
    """
    ev = sample.events
    t, x, y = ev.t, ev.x, ev.y
    if sample.fully_visible_us is not None:
        keep = (t >= sample.fully_visible_us[0]) & (t < sample.fully_visible_us[1])
        if keep.sum() >= 16:
            x, y = x[keep], y[keep]
    if x.size < 16:
        return None
    xy = np.column_stack([x, y]).astype(np.float64)
    xy -= xy.mean(axis=0)
    _, axes = np.linalg.eigh(np.cov(xy.T))  # eigenvalues ascending: the last column is the major axis
    along = xy @ axes[:, 1 if measure == "length" else 0]
    lo, hi = np.percentile(along, [(100.0 - spread) / 2, (100.0 + spread) / 2])
    return float(hi - lo) + 1.0


class SizeGateConfig(StageConfig):
    min_extent: float = Field(
        10.0, ge=0, description="Smallest extent still 'ok' (in `units`)", json_schema_extra={"unit": "px|mm"}
    )
    max_extent: float = Field(
        40.0, gt=0, description="Largest extent still 'ok' (in `units`)", json_schema_extra={"unit": "px|mm"}
    )
    units: Literal["px", "mm"] = Field("px", description="Unit of min_extent and max_extent")
    px_per_mm: float = Field(
        4.0, gt=0, le=1e4, description="Calibration used when units = 'mm'", json_schema_extra={"unit": "px/mm"}
    )
    measure: Literal["length", "width"] = Field(
        "length", description="Which extent: the longer axis (length) or the shorter one (width)"
    )
    spread: float = Field(
        90.0, gt=0, le=100, description="Central share of the events measured per axis", json_schema_extra={"unit": "%"}
    )

    @model_validator(mode="after")
    def _range(self):
        if self.min_extent >= self.max_extent:
            raise ValueError(f"min_extent ({self.min_extent}) must be below max_extent ({self.max_extent})")
        return self


class SizeGate(ClassifierStage):
    """Labels each object small, ok or large by its measured extent (for the eject sorter)."""

    name = "size_gate"
    summary = "Label objects small / ok / large by their measured extent (px or mm)"
    Config = SizeGateConfig

    def process(self, sample: ObjectSample) -> Decision:
        c = self.config
        size = extent_px(sample, c.measure, c.spread)
        if size is None:  # the classifier's "unsure": the sorter's unsure policy decides
            return Decision(sample.object_id, None, 0.0, source=sample.source, extra={"extent": None})
        if c.units == "mm":
            size /= c.px_per_mm
        label = "small" if size < c.min_extent else "large" if size > c.max_extent else "ok"
        return Decision(
            sample.object_id, label, 1.0, {label: 1.0}, source=sample.source, extra={"extent": round(size, 3)}
        )
