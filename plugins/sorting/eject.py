"""The ``eject`` sorter: air-jet nozzles along an ejection line, fired when the object's centre gets there.

From the object's track state (constant velocity, or constant acceleration for
free fall) the stage predicts when and where the centre crosses the ejection
line (:func:`~evsort.inspection.sorting.predict_crossing`), picks the nozzles of
the bar that cover the object there, and tells the valve to open
``valve_delay_us`` before the crossing for ``pulse_us``. An object whose valve
would have to open — or whose centre crosses — before the decision is made is
reported as ``late``, never dropped. Objects below ``min_confidence`` (or
without a label: the classifier's own "unsure") are ``unsure`` and handled by
the ``unsure`` policy: ejected, passed, or sent to a third bin (action
``"unsure"``, fired like an ejection on the third bin's valves).

While the object is still wholly in view after the decision, the tracker's
later :class:`~evsort.inspection.objects.ObjectUpdate` s refine the crossing
(``refine``): each new state is appended to the rows the crossing was fitted
to (the newest ``refine_window_us`` of them are refitted).

* An object the valve fires at (ejected, or unsure into the third bin): when the
  refitted crossing moves by more than ``refine_sigma`` standard deviations of the
  refit's prediction (and at least ``refine_min_change_us``) before the valve is
  due, the stage emits a revised decision — the same object, ``revision`` one
  higher, the new crossing, nozzles and firing time; the first ones stay in
  ``extra`` (``cross_t0_us``, ``eject_t0_us``). Each revision re-commands the
  valve, so a change within the refit's own spread is not sent: such an object's
  crossing stays the one its valve was timed to.
* An object that passes (no valve): its crossing follows the newest state
  without any threshold, and once refinement ends for it (it starts to leave the
  view, its track ends, its predicted crossing comes, or the stream ends) one
  revision carries the crossing of the latest state, when that moved by at least
  ``refine_min_change_us``. Its action stays what it was.

The runner hands revisions to the stages after the sorter and yields them in
:attr:`PacketResult.revisions` (a batch run's row takes the latest). Refinement
stops for an object once its centre comes within its own half length (plus
``refine_margin_px``) of the edge it leaves by: from there on only part of it is
seen and its measured centre lags.

Every decision carries its two latencies: ``stream_latency_us`` (the stream
time at the decision − the end of the object's window) and
``processing_latency_us`` (wall time from the arrival of the packet that closed
the window to the decision), read from the runner's
:class:`~evsort.inspection.clock.StreamClock`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from evsort.inspection.objects import Decision, ObjectSummary, ObjectUpdate, TrackState
from evsort.inspection.sorting import Crossing, EjectionLine, crossing_sigma_us, predict_crossing
from evsort.inspection.stages import SorterStage, StageConfig, StreamContext
from evsort.inspection.track_fit import fit_state

__all__ = ["EjectConfig", "EjectSorter"]

#: How far back a crossing may lie and still be reported (as late) rather than as no crossing.
PAST_CROSSING_US = 1_000_000


class EjectConfig(StageConfig):
    line: tuple[tuple[float, float], tuple[float, float]] = Field(
        ((446.0, 0.0), (446.0, 260.0)),
        description="Ejection line: two points [[x0, y0], [x1, y1]] in `units` (sensor coordinates, "
        "may lie outside the view)",
    )
    units: Literal["px", "mm"] = Field("px", description="Unit of line, nozzle_pitch, nozzle_offset and object_width")
    px_per_mm: float = Field(
        4.0, gt=0, le=1e4, description="Calibration used when units = 'mm'", json_schema_extra={"unit": "px/mm"}
    )
    nozzles: int = Field(26, ge=1, le=4096, description="Nozzles on the bar along the line")
    nozzle_pitch: float = Field(10.0, gt=0, description="Distance between neighbouring nozzles (in `units`)")
    nozzle_offset: float = Field(
        5.0, description="Distance along the line from its first point to the centre of nozzle 0 (in `units`)"
    )
    object_width: float = Field(
        0.0, ge=0, description="Width fired at, centred on the object (0: the one nozzle under the centre)"
    )
    valve_delay_us: int = Field(
        2000,
        ge=0,
        le=10_000_000,
        description="Time from the command to the valve being open",
        json_schema_extra={"unit": "us"},
    )
    pulse_us: int = Field(
        3000, ge=1, le=10_000_000, description="How long the valve stays open", json_schema_extra={"unit": "us"}
    )
    eject_classes: list[str] = Field(default_factory=list, description="Classes that are ejected (all others pass)")
    min_confidence: float = Field(0.0, ge=0, le=1, description="Below this confidence an object is unsure")
    unsure: Literal["eject", "pass", "bin"] = Field(
        "bin", description="What happens to unsure objects: eject, pass, or a third bin"
    )
    motion: Literal["auto", "cv", "ca"] = Field(
        "auto", description="Extrapolation: the tracker's model (auto), constant velocity or constant acceleration"
    )

    refine: bool = Field(
        True, description="Refine the crossing (and valve time) with the tracker's later states while it is in view"
    )
    refine_window_us: int = Field(
        60_000,
        ge=1000,
        le=10_000_000,
        description="Refits use the track rows of this last stretch of time",
        json_schema_extra={"unit": "us"},
    )
    refine_sigma: float = Field(
        3.0, ge=0, le=100, description="A revision is emitted when the crossing moves by more than this many sigmas"
    )
    refine_min_change_us: int = Field(
        20, ge=0, le=1_000_000, description="...and by at least this much (a passing object's crossing: this alone)",
        json_schema_extra={"unit": "us"}
    )
    refine_margin_px: float = Field(
        5.0,
        ge=0,
        le=1000,
        description="Stop refining when the object's leading edge comes this close to the view's border",
        json_schema_extra={"unit": "px"},
    )

    @model_validator(mode="after")
    def _distinct_points(self):
        (x0, y0), (x1, y1) = self.line
        if x0 == x1 and y0 == y1:
            raise ValueError("line: the two points must differ")
        return self


class EjectSorter(SorterStage):
    """Predicts each object's crossing of the ejection line and which nozzles fire when."""

    name = "eject"
    summary = (
        "Ejection line with a nozzle bar: crossing time and place from the track state, valve timing, late objects"
    )
    Config = EjectConfig

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        self.on_config_changed()
        self._pending: dict[int, _Pending] = {}
        self._revisions: list[Decision] = []

    def setup(self, context: StreamContext) -> None:
        super().setup(context)
        self.reset()

    def reset(self) -> None:
        self._pending = {}
        self._revisions = []
        self._listen(False)

    def finish(self) -> list:
        for oid in list(self._pending):  # the stream ends: passing objects keep the latest crossing seen
            self._stop_refining(oid)
        self._listen(False)
        return []

    def _listen(self, on: bool) -> None:
        """Subscribe to the tracker's updates only while a decision is being refined: the tracker builds them
        only for a listener (on the conveyor demo that work was a fifth of the tracker's time)."""
        ctx = self.context
        if ctx is None:
            return
        if on:
            ctx.updates.subscribe(self._on_update)
        else:
            ctx.updates.unsubscribe(self._on_update)

    def take_revisions(self) -> list[Decision]:
        """Revised decisions made since the last call (the runner collects them after every packet)."""
        clock = self.context.clock if self.context is not None else None
        now = clock.now_us if clock is not None else None
        if now is not None:
            for oid, p in list(self._pending.items()):
                if now >= p.due_us():  # fired or crossed, whether or not the tracker still says anything
                    self._stop_refining(oid)
        if not self._pending:
            self._listen(False)  # here, not inside the tracker's publishing loop
        out, self._revisions = self._revisions, []
        return out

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
        cross = predict_crossing(
            obj.state, self.line, None if c.motion == "auto" else c.motion, PAST_CROSSING_US, upstream
        )
        if cross is None:
            d.action = "no_crossing"
            return d
        self._apply(d, cross, now_us)
        d.extra["cross_t0_us"] = d.cross_t_us
        d.extra["eject_t0_us"] = d.actuate_at_us
        rows, obj.fit_rows = obj.fit_rows, None  # the sorter keeps its own copy while it refines
        if c.refine and d.action == intended and rows is not None:
            self._pending[int(d.object_id)] = _Pending(d, np.array(rows, np.float64), obj)
            self._listen(True)
        return d

    def _model(self, state: TrackState) -> str:
        m = self.config.motion
        if m != "auto":
            return m
        return "ca" if (state.ax_px_per_ms2 or state.ay_px_per_ms2) else "cv"

    def _apply(self, d: Decision, cross: Crossing, now_us) -> None:
        """Crossing, nozzles, firing time and action of ``d`` from ``cross`` at stream time ``now_us``."""
        c = self.config
        intended = d.extra["intended"]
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

    # refinement --------------------------------------------------------------------
    def _inside_px(self, st: TrackState) -> float:
        """Distance from the centre to the view's border along the direction of motion."""
        ctx = self.context
        speed = math.hypot(st.vx_px_per_ms, st.vy_px_per_ms)
        if ctx is None or not ctx.width or speed <= 0:
            return math.inf
        ux, uy = st.vx_px_per_ms / speed, st.vy_px_per_ms / speed
        out = math.inf
        for u, p, size in ((ux, st.x_px, ctx.width), (uy, st.y_px, ctx.height)):
            if u > 1e-9:
                out = min(out, (size - 0.5 - p) / u)
            elif u < -1e-9:
                out = min(out, (p + 0.5) / -u)
        return out

    def _on_update(self, u: ObjectUpdate) -> None:
        p = self._pending.get(u.object_id)
        if p is None:
            return
        c = self.config
        clock = self.context.clock if self.context is not None else None
        now = clock.now_us if clock is not None else None
        d = p.decision
        fires = d.actuate_at_us is not None
        st = u.state
        if (
            u.final
            or (now is not None and now >= p.due_us())
            or not math.isfinite(st.x_px)
            or self._inside_px(st) < p.half_extent() + c.refine_margin_px
        ):
            self._stop_refining(u.object_id)  # fired, crossed, gone, or leaving the view: its centre is no longer all
            return
        if st.t_us <= p.rows[-1, 0]:
            return
        rows = np.vstack([p.rows, [[st.t_us, st.x_px, st.y_px]]])
        p.rows = rows[rows[:, 0] >= st.t_us - c.refine_window_us]
        obj = d.object
        if obj is None:  # (a decision is pending only for an object it was made for)
            return
        model = self._model(obj.state)
        fit = fit_state(p.rows, 2 if model == "ca" else 1, int(u.object_id))
        ctx = self.context
        upstream = (ctx.width / 2.0, ctx.height / 2.0) if ctx is not None and ctx.width else None
        cross = predict_crossing(fit, self.line, model, PAST_CROSSING_US, upstream)
        if cross is None:
            return
        if not fires:
            p.latest = (fit, cross)  # no valve to re-command: told once, when refinement ends
            return
        sigma = crossing_sigma_us(fit, self.line, cross, model) or 0.0
        moved = abs(cross.t_us - d.cross_t_us)
        if moved < max(c.refine_min_change_us, c.refine_sigma * sigma):
            return  # the new fit does not show, beyond its own spread, that the time it was told is wrong
        new_fire = round(cross.t_us - c.valve_delay_us)
        if now is not None and new_fire < now:
            return  # the better time has already gone by: the valve keeps the time it was told
        rev = self._revised(d, fit, now)
        self._apply(rev, cross, now)
        p.decision = rev
        self._revisions.append(rev)

    def _revised(self, d: Decision, fit: TrackState, now) -> Decision:
        """A copy of ``d`` one revision higher, made at stream time ``now`` from the state ``fit``."""
        obj = d.object
        rev = dataclasses.replace(
            d, extra=dict(d.extra), revision=d.revision + 1,
            object=dataclasses.replace(obj, state=fit) if obj is not None else None,
        )
        rev.t_decision_us = now
        rev.extra["revised_at_us"] = now
        return rev

    def _stop_refining(self, object_id: int) -> None:
        """Refinement of ``object_id`` ends: a passing object's crossing is revised to its latest state's."""
        p = self._pending.pop(object_id)
        if p.latest is None or p.decision.actuate_at_us is not None:
            return
        fit, cross = p.latest
        d = p.decision
        if abs(cross.t_us - d.cross_t_us) < self.config.refine_min_change_us:
            return
        clock = self.context.clock if self.context is not None else None
        rev = self._revised(d, fit, clock.now_us if clock is not None else None)
        rev.cross_t_us, rev.cross_x_px, rev.cross_y_px = cross.t_us, cross.x_px, cross.y_px  # action as decided
        self._revisions.append(rev)


@dataclasses.dataclass
class _Pending:
    """A decision still being refined: its latest version, the rows its crossing is fitted to and (passing objects)
    the newest refit and its crossing, not yet told."""

    decision: Decision
    rows: np.ndarray
    summary: ObjectSummary
    latest: tuple[TrackState, Crossing] | None = None

    def half_extent(self) -> float:
        """Half the object's length along its motion: read when needed, since the runner measures it after the
        decision (0 when it could not be measured: the centre alone must stay inside)."""
        he = self.summary.half_extent_px
        return he if he is not None else 0.0

    def due_us(self) -> float:
        """Stream time at which refining ends: the valve opens, or (passing) the centre crosses, as told or as seen
        since."""
        d = self.decision
        if d.actuate_at_us is not None:
            return d.actuate_at_us
        told = d.cross_t_us if d.cross_t_us is not None else math.inf
        return min(told, self.latest[1].t_us) if self.latest is not None else told
