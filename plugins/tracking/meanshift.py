"""Mean-shift + Kalman multi-object tracker with a fixed-size ROI per object (ALGORITHMS.md §5).

Per packet: the filtered events are binned once (weighted by age with the
temporal part of the paper's kernel over ``(x, y, w·(t_end − t))``); mean-shift
runs from each live track's predicted centre and from density seeds; modes with
enough support become measurements; measurements are assigned to tracks by
optimal assignment within a gate; each track's centre is Kalman-filtered
(constant velocity or constant acceleration). A new cluster becomes an object
after ``confirmations`` successive packets with at least ``min_events``
events; a track coasts through gaps up to ``max_coast_us`` and ends when it
leaves the sensor or stays unsupported. The object sample is emitted then.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field
from scipy.optimize import linear_sum_assignment

from evsort.inspection.objects import ObjectSample
from evsort.inspection.packets import Packet
from evsort.inspection.stages import StageConfig, StreamContext, TrackerStage
from evsort.plugins.tracking import _density
from evsort.plugins.tracking.kalman import CentreFilter
from evsort.plugins.tracking.samples import ObjectBuilder, hand_out_events


class MeanShiftConfig(StageConfig):
    roi_size: int = Field(60, ge=4, le=1024, description="Side of the square ROI around each object", json_schema_extra={"unit": "px"})
    bandwidth_px: float | None = Field(None, gt=0.5, le=200, description="Spatial standard deviation of the mean-shift Gaussian kernel (default: a third of the ROI, so a ring-shaped object still has its mode at the centre)", json_schema_extra={"unit": "px"})
    time_scale_us: float = Field(1000.0, gt=0, le=1e6, description="Temporal scale of the kernel: events this much older than the packet end weigh exp(-1/2)", json_schema_extra={"unit": "us"})
    cell_px: int = Field(4, ge=1, le=16, description="Bin size of the density grid mean-shift runs on", json_schema_extra={"unit": "px"})
    min_events: int = Field(50, ge=1, description="Events a cluster needs in one packet to count as a measurement", json_schema_extra={"unit": "events"})
    confirmations: int = Field(1, ge=1, le=100, description="Successive packets with a measurement before a cluster becomes an object")
    support_radius_px: float | None = Field(None, gt=0, description="Radius counted as a cluster's support (default: half the ROI)", json_schema_extra={"unit": "px"})
    gate_px: float | None = Field(None, gt=0, description="Largest distance between a track's prediction and a measurement it may take (default: half the ROI)", json_schema_extra={"unit": "px"})
    merge_px: float | None = Field(None, gt=0, description="Modes closer than this are one cluster (default: the bandwidth)", json_schema_extra={"unit": "px"})
    max_coast_us: int = Field(3000, ge=0, le=10_000_000, description="How long a confirmed track survives without measurements", json_schema_extra={"unit": "us"})
    min_lifetime_us: int = Field(2000, ge=0, description="Shorter tracks are dropped as noise", json_schema_extra={"unit": "us"})
    motion_model: Literal["cv", "ca"] = Field("cv", description="Kalman model: constant velocity (cv) or constant acceleration (ca, free fall)")
    measurement_px: float = Field(1.0, gt=0, le=100, description="Standard deviation of a centre measurement", json_schema_extra={"unit": "px"})
    process_noise: float = Field(0.05, gt=0, le=1e4, description="Spectral density of the white noise driving the motion model")
    initial_velocity_px_per_ms: tuple[float, float] = Field((0.0, 0.0), description="Typical velocity of new objects (vx, vy)", json_schema_extra={"unit": "px/ms"})
    initial_velocity_std: float = Field(5.0, gt=0, description="Uncertainty of that guess", json_schema_extra={"unit": "px/ms"})
    max_iter: int = Field(20, ge=1, le=200, description="Mean-shift iterations per seed")
    margin_px: float = Field(8.0, ge=0, le=200, description="Extra border kept around the ROI while a track lives (motion within a packet)", json_schema_extra={"unit": "px"})


class MeanShiftTracker(TrackerStage):
    """Mean-shift detection with Kalman-filtered centres and a fixed ROI per object."""

    name = "meanshift"
    summary = "Mean-shift + Kalman multi-object tracker with a fixed-size ROI per object"
    Config = MeanShiftConfig

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        self.reset()

    def reset(self) -> None:
        self.tracks: list[ObjectBuilder] = []
        self._next_id = 1
        self.finished = 0

    def setup(self, context: StreamContext) -> None:
        super().setup(context)
        self.reset()

    def _grids(self, n_events: int):
        """Density grids reused across packets (kernels zero only the cells they touched)."""
        c = self.config
        gw = -(-self.context.width // c.cell_px)
        gh = -(-self.context.height // c.cell_px)
        g = getattr(self, "_grid_cache", None)
        if g is None or g[0].shape != (gh, gw):
            g = (np.zeros((gh, gw), np.int32), np.zeros((4, gh, gw)), np.zeros(gh * gw, np.int64))
            self._grid_cache = g
        return g

    # helpers -----------------------------------------------------------------------
    def _radius(self, value, default):
        return float(value) if value is not None else default

    def _new_track(self, t_us: float, xy) -> ObjectBuilder:
        c = self.config
        filt = CentreFilter(
            int(t_us), (float(xy[0]), float(xy[1])), c.motion_model, c.measurement_px, c.process_noise,
            tuple(c.initial_velocity_px_per_ms), c.initial_velocity_std,
        )
        b = ObjectBuilder(0, filt, c.roi_size, (self.context.width, self.context.height))
        return b

    def _outside(self, xy) -> bool:
        h = self.config.roi_size / 2.0
        w, hgt = self.context.width, self.context.height
        return xy[0] < -h or xy[1] < -h or xy[0] > w + h or xy[1] > hgt + h

    # processing --------------------------------------------------------------------
    def process(self, packet: Packet) -> list[ObjectSample]:
        if self.context is None:
            self.setup(StreamContext(packet.events.width, packet.events.height))
        c = self.config
        ev = packet.events
        t_end = packet.t_end
        done: list[ObjectSample] = []
        half_roi = c.roi_size / 2.0
        gate = self._radius(c.gate_px, half_roi)
        bandwidth = self._radius(c.bandwidth_px, c.roi_size / 3.0)
        merge = self._radius(c.merge_px, bandwidth)
        radius = self._radius(c.support_radius_px, half_roi)
        preds = np.array([b.filter.predicted(t_end) for b in self.tracks]).reshape(-1, 2)

        measurements = np.empty((0, 2))
        ages = np.empty(0)
        if len(ev) >= c.min_events:
            gn, gf, touched = self._grids(len(ev))
            measurements, ages = _density.detect(
                ev.x, ev.y, ev.t, t_end, gn, gf, touched, np.ascontiguousarray(preds, dtype=np.float64),
                self.context.width, self.context.height, c.cell_px, c.time_scale_us, bandwidth,
                max(1, int(round(bandwidth / c.cell_px))), max(1, c.min_events // 4), half_roi, merge, radius,
                c.min_events, c.max_iter,
            )

        # assign measurements to tracks
        matched_tracks: dict[int, int] = {}
        if len(self.tracks) and len(measurements):
            cost = np.linalg.norm(preds[:, None, :] - measurements[None, :, :], axis=2)
            big = 1e9
            cost_g = np.where(cost <= gate, cost, big)
            ri, ci = linear_sum_assignment(cost_g)
            for r, k in zip(ri, ci):
                if cost_g[r, k] < big:
                    matched_tracks[r] = k
        used = set(matched_tracks.values())

        survivors: list[ObjectBuilder] = []
        moves = []  # (t0, t1, c0, c1) of each survivor's centre during this packet
        for i, b in enumerate(self.tracks):
            t_prev = b.filter.t
            prev_xy = b.filter.s[:, 0].copy()
            if i in matched_tracks:
                k = matched_tracks[i]
                t_meas = max(t_prev + 1.0, t_end - ages[k])
                b.filter.step(t_meas, measurements[k])
                b.hits += 1
                b.last_hit_us = t_meas
            else:
                if b.hits < c.confirmations:
                    continue  # tentative cluster not seen again: forget it
                if t_end - b.last_hit_us > c.max_coast_us or self._outside(b.filter.predicted(t_end)):
                    s = self._finish(b)
                    if s is not None:
                        done.append(s)
                    continue
                b.filter.step(float(t_end), None)
            if b.hits >= c.confirmations and b.object_id == 0:
                b.object_id = self._next_id
                self._next_id += 1
            survivors.append(b)
            moves.append((t_prev, b.filter.t, prev_xy, b.filter.s[:, 0].copy()))

        for k in range(len(measurements)):
            if k in used:
                continue
            b = self._new_track(t_end - ages[k], measurements[k])
            if c.confirmations <= 1:
                b.object_id = self._next_id
                self._next_id += 1
            survivors.append(b)
            moves.append((float(packet.t_start), float(t_end), measurements[k], measurements[k]))
        self.tracks = survivors
        if survivors:
            hand_out_events(packet, survivors, moves, c.roi_size / 2.0 + c.margin_px)
        return done

    def _finish(self, b: ObjectBuilder) -> ObjectSample | None:
        if b.object_id == 0:
            return None
        span = b.filter.t - b.filter.t_first
        if span < self.config.min_lifetime_us:
            return None
        self.finished += 1
        return b.build(self.context.source if self.context else None)

    def finish(self) -> list[ObjectSample]:
        out = []
        for b in self.tracks:
            if b.hits >= self.config.confirmations:
                s = self._finish(b)
                if s is not None:
                    out.append(s)
        self.tracks = []
        return out
