"""The ``eject`` sorter: air-jet nozzles along an ejection line, fired when the object's centre gets there.

From the object's track state (constant velocity, or constant acceleration for
free fall) the stage predicts when and where the centre crosses the ejection
line (:func:`~evsort.inspection.sorting.predict_crossing`), picks the nozzles of
the bar that cover the object there, and tells the valve to open
``valve_delay_us`` before the crossing for ``pulse_us``. An object whose valve
would have to open — or whose centre crosses — before the decision is made is
reported as ``late``, never dropped. Objects below ``min_confidence`` (or
without a label: the classifier's own "unsure") are ``unsure`` and handled by the ``unsure`` policy: ejected, passed, or sent to a
third bin (action ``"unsure"``, fired like an ejection on the third bin's valves).

Every decision carries its two latencies: ``stream_latency_us`` (the stream
time at the decision − the end of the object's window) and
``processing_latency_us`` (wall time from the arrival of the packet that closed
the window to the decision), read from the runner's
:class:`~evsort.inspection.clock.StreamClock`.
"""

from __future__ import annotations

import time
from typing import Literal

from evsort.inspection.objects import Decision
from evsort.inspection.sorting import EjectionLine, predict_crossing
from evsort.inspection.stages import SorterStage, StageConfig
from pydantic import Field, model_validator

__all__ = ["EjectConfig", "EjectSorter"]

#: How far back a crossing may lie and still be reported (as late) rather than as no crossing.
PAST_CROSSING_US = 1_000_000


class EjectConfig(StageConfig):
    line: tuple[tuple[float, float], tuple[float, float]] = Field(
        ((446.0, 0.0), (446.0, 260.0)),
        description="Ejection line: two points [[x0, y0], [x1, y1]] in `units` (sensor coordinates; may lie outside the view)",
    )
    units: Literal["px", "mm"] = Field("px", description="Unit of line, nozzle_pitch, nozzle_offset and object_width")
    px_per_mm: float = Field(4.0, gt=0, le=1e4, description="Calibration used when units = 'mm'", json_schema_extra={"unit": "px/mm"})
    nozzles: int = Field(26, ge=1, le=4096, description="Nozzles on the bar along the line")
    nozzle_pitch: float = Field(10.0, gt=0, description="Distance between neighbouring nozzles (in `units`)")
    nozzle_offset: float = Field(5.0, description="Distance along the line from its first point to the centre of nozzle 0 (in `units`)")
    object_width: float = Field(0.0, ge=0, description="Width fired at, centred on the object (0: the one nozzle under the centre)")
    valve_delay_us: int = Field(2000, ge=0, le=10_000_000, description="Time from the command to the valve being open", json_schema_extra={"unit": "us"})
    pulse_us: int = Field(3000, ge=1, le=10_000_000, description="How long the valve stays open", json_schema_extra={"unit": "us"})
    eject_classes: list[str] = Field(default_factory=list, description="Classes that are ejected (all others pass)")
    min_confidence: float = Field(0.0, ge=0, le=1, description="Below this confidence an object is unsure")
    unsure: Literal["eject", "pass", "bin"] = Field("bin", description="What happens to unsure objects: eject, pass, or a third bin")
    motion: Literal["auto", "cv", "ca"] = Field("auto", description="Extrapolation: the tracker's model (auto), constant velocity or constant acceleration")

    @model_validator(mode="after")
    def _distinct_points(self):
        (x0, y0), (x1, y1) = self.line
        if x0 == x1 and y0 == y1:
            raise ValueError("line: the two points must differ")
        return self


class EjectSorter(SorterStage):
    """Predicts each object's crossing of the ejection line and which nozzles fire when."""

    name = "eject"
    summary = "Ejection line with a nozzle bar: crossing time and place from the track state, valve timing, late objects"
    Config = EjectConfig

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        self.on_config_changed()

    def on_config_changed(self) -> None:
        c = self.config
        k = c.px_per_mm if c.units == "mm" else 1.0
        self.line = EjectionLine.from_units(c.line[0], c.line[1], c.nozzles, c.nozzle_pitch, c.nozzle_offset, k)
        self._width_px = c.object_width * k
        self._eject = frozenset(c.eject_classes)

    def _intended(self, d: Decision) -> str:
        c = self.config
        if d.label is None or d.confidence < c.min_confidence:  # a classifier's own "unsure" has no label
            return {"eject": "eject", "pass": "pass", "bin": "unsure"}[c.unsure]
        return "eject" if d.label in self._eject else "pass"

    def process(self, d: Decision) -> Decision:
        c = self.config
        obj = d.object
        clock = self.context.clock if self.context is not None else None
        window_end = obj.window_end_us if obj is not None else None
        now_us = clock.now_us if clock is not None and clock.now_us is not None else window_end
        now_ns = time.perf_counter_ns()
        d.t_decision_us = now_us
        if window_end is not None and now_us is not None:
            d.stream_latency_us = float(now_us - window_end)
            d.latency_us = int(now_us - window_end)
            if clock is not None:
                lat = clock.processing_latency_ns(window_end - 1, now_ns)
                d.processing_latency_us = lat / 1000.0 if lat is not None else None
        intended = self._intended(d)
        d.extra["intended"] = intended
        if obj is None:
            d.action = "no_crossing"
            return d
        ctx = self.context
        upstream = (ctx.width / 2.0, ctx.height / 2.0) if ctx is not None and ctx.width else None
        cross = predict_crossing(obj.state, self.line, None if c.motion == "auto" else c.motion, PAST_CROSSING_US,
                                 upstream)
        if cross is None:
            d.action = "no_crossing"
            return d
        d.cross_t_us, d.cross_x_px, d.cross_y_px = cross.t_us, cross.x_px, cross.y_px
        fires = intended in ("eject", "unsure")
        if fires:
            d.nozzles = self.line.nozzles_for(cross.along_px, self._width_px)
            d.nozzle = d.nozzles[0] if d.nozzles else None
            d.actuate_at_us = round(cross.t_us - c.valve_delay_us)
            d.extra["valve_close_us"] = d.actuate_at_us + c.pulse_us
        deadline = d.actuate_at_us if fires else cross.t_us
        if now_us is not None and deadline < now_us:
            d.action = "late"
        elif fires and not d.nozzles:
            d.action = "off_bar"  # crosses the line beyond the nozzle bar's reach
        else:
            d.action = intended
        return d
