"""Mean-shift + Kalman multi-object tracker with a fixed-size ROI per object (ALGORITHMS.md §5).

Per packet: the filtered events are binned once (weighted by age with the
temporal part of the paper's kernel over ``(x, y, w·(t_end − t))``); mean-shift
runs from each live track's predicted centre and from density seeds; modes with
enough support become measurements; measurements are assigned to tracks by
nearest-pair assignment within a gate; each track's centre is Kalman-filtered
(constant velocity or constant acceleration). A new cluster becomes an object
after ``confirmations`` successive packets with at least ``min_events``
events; a track coasts through gaps up to ``max_coast_us`` and ends when it
leaves the sensor or stays unsupported. The object sample is handed on as
soon as its fully-visible span ends (the ROI starts to leave the sensor), with
the track state at that moment; the track's later states are published as
:class:`~evsort.inspection.objects.ObjectUpdate` s until it ends
(``handoff = "track_end"``: the sample is emitted when the track ends instead).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from evsort.inspection.events import Frames
from evsort.inspection.objects import ObjectSample, ObjectUpdate, TrackState
from evsort.inspection.packets import Packet
from evsort.inspection.stages import StageConfig, StreamContext, TrackerStage
from evsort.plugins.windows.functional import sample_span
from evsort.plugins.windows.incremental import CONTRAST_CURVE_KEY, CurveBuilder

from . import _density, _layout, _table
from ._layout import EventColumns, PacketTables, TrackTables
from .lagged import LaggedTrack, live_uids
from .samples import build_sample, roi_events_from_log

_track_packet_flat = _table.track_packet_flat  # looked up once: process() calls it on every packet


class MeanShiftConfig(StageConfig):
    roi_size: int = Field(
        60, ge=4, le=1024, description="Side of the square ROI around each object", json_schema_extra={"unit": "px"}
    )
    bandwidth_px: float | None = Field(
        None,
        gt=0.5,
        le=200,
        description=(
            "Spatial standard deviation of the mean-shift Gaussian kernel (default: a third of the ROI, so a "
            "ring-shaped object still has its mode at the centre)"
        ),
        json_schema_extra={"unit": "px"},
    )
    time_scale_us: float = Field(
        1000.0,
        gt=0,
        le=1e6,
        description="Temporal scale of the kernel: events this much older than the packet end weigh exp(-1/2)",
        json_schema_extra={"unit": "us"},
    )
    cell_px: int = Field(
        4, ge=1, le=16, description="Bin size of the density grid mean-shift runs on", json_schema_extra={"unit": "px"}
    )
    min_events: int = Field(
        50,
        ge=1,
        description="Events a cluster needs in one packet to count as a measurement",
        json_schema_extra={"unit": "events"},
    )
    confirmations: int = Field(
        1, ge=1, le=100, description="Successive packets with a measurement before a cluster becomes an object"
    )
    support_radius_px: float | None = Field(
        None,
        gt=0,
        description="Radius counted as a cluster's support (default: half the ROI)",
        json_schema_extra={"unit": "px"},
    )
    gate_px: float | None = Field(
        None,
        gt=0,
        description=(
            "Largest distance between a track's prediction and a measurement it may take (default: half the ROI)"
        ),
        json_schema_extra={"unit": "px"},
    )
    split_touching: bool = Field(
        False,
        description=(
            "Keep touching objects apart: a tracked object's predicted centre is its mode (no mean-shift onto a "
            "neighbour), each event goes to the nearest object, and new objects are seeded wherever no tracked "
            "object's last extent reaches (crowded belts)"
        ),
    )
    touching_partition: Literal["box", "outline"] = Field(
        "box",
        description=(
            "With split_touching, how the events of objects that touch a neighbour are shared out: by the box of "
            "each track (its prediction and largest extent), or, among the tracks whose boxes hold an event, by "
            "the nearest of their own outline ellipses (learnt from the events each owned in the packets before, "
            "moved by its predicted motion), so that objects whose boxes overlap keep their own arcs"
        ),
    )
    object_px: float | None = Field(
        None,
        gt=0,
        description=(
            "Largest side of one object; with split_touching, a cluster whose extent is larger is split into the "
            "connected components of its event image (default: no split)"
        ),
        json_schema_extra={"unit": "px"},
    )
    seed_exclusion_px: float | None = Field(
        None,
        gt=0,
        description=(
            "No new object is seeded within this distance of a tracked object whose extent is not known (default: "
            "half the ROI)"
        ),
        json_schema_extra={"unit": "px"},
    )
    merge_px: float | None = Field(
        None,
        gt=0,
        description="Modes closer than this are one cluster (default: the bandwidth)",
        json_schema_extra={"unit": "px"},
    )
    max_coast_us: int = Field(
        3000,
        ge=0,
        le=10_000_000,
        description="How long a confirmed track survives without measurements",
        json_schema_extra={"unit": "us"},
    )
    min_lifetime_us: int = Field(
        2000, ge=0, description="Shorter tracks are dropped as noise", json_schema_extra={"unit": "us"}
    )
    motion_model: Literal["cv", "ca"] = Field(
        "cv", description="Kalman model: constant velocity (cv) or constant acceleration (ca, free fall)"
    )
    measurement_px: float = Field(
        1.0, gt=0, le=100, description="Standard deviation of a centre measurement", json_schema_extra={"unit": "px"}
    )
    process_noise: float = Field(
        0.05, gt=0, le=1e4, description="Spectral density of the white noise driving the motion model"
    )
    initial_velocity_px_per_ms: tuple[float, float] = Field(
        (0.0, 0.0), description="Typical velocity of new objects (vx, vy)", json_schema_extra={"unit": "px/ms"}
    )
    initial_velocity_std: float = Field(
        5.0, gt=0, description="Uncertainty of that guess", json_schema_extra={"unit": "px/ms"}
    )
    centre: Literal["extent", "silhouette", "centroid"] = Field(
        "extent",
        description=(
            "Object centre: midpoint of the events' robust extent (texture-proof), centroid of the silhouette "
            "from its chords along the tracks' mean motion (texture-proof, and not pulled by a bent or lopsided "
            "outline; the extent midpoint until a track is confirmed), or the events' kernel-weighted centroid"
        ),
    )
    extent_percentile: float = Field(
        3.0,
        gt=0,
        lt=50,
        description="Percentile that bounds the extent on each side (robust to stray events)",
        json_schema_extra={"unit": "%"},
    )
    max_iter: int = Field(20, ge=1, le=200, description="Mean-shift iterations per seed")
    margin_px: float = Field(
        8.0,
        ge=0,
        le=200,
        description="Extra border kept around the ROI while a track lives (motion within a packet)",
        json_schema_extra={"unit": "px"},
    )
    max_tracks: int = Field(
        64,
        ge=1,
        le=4096,
        description="Tracks (tentative ones included) alive at once; further clusters are ignored and counted",
    )
    handoff_span: Literal["roi", "object"] = Field(
        "roi",
        description=(
            "Which fully-visible span ends at the hand-off: the ROI's (wholly on the sensor; the sample's "
            "fully_visible_us) or the object's own measured extent (later by (ROI - object size) / 2 / speed; needs "
            "centre = extent)"
        ),
    )
    placement: Literal["smoothed", "lagged"] = Field(
        "smoothed",
        description=(
            "How each event is placed in its ROI: at hand-off, from the track smoothed over its whole history "
            "(RTS), or while the track lives, once its time is placement_lag_us old, from a fixed-lag smoother "
            "(the state of each track node fixed at that age), so that little is left for the hand-off packet"
        ),
    )
    placement_lag_us: int = Field(
        2000,
        ge=0,
        le=1_000_000,
        description="With placement = lagged: how old a track node is when its state is fixed",
        json_schema_extra={"unit": "us"},
    )
    placement_every_us: int = Field(
        4000,
        ge=1,
        le=1_000_000,
        description=(
            "With placement = lagged: how often the live tracks' nodes are fixed and their events placed (not in "
            "a packet that hands a sample on: then in the next one)"
        ),
        json_schema_extra={"unit": "us"},
    )
    curve_window_us: int | None = Field(
        None,
        ge=1,
        le=1_000_000,
        description=(
            "With placement = lagged: also count the CBW contrast curve of windows this long as the events are "
            "placed, so the classifier's CBW is only its argmax (set it to the model's window; default: none)"
        ),
        json_schema_extra={"unit": "us"},
    )
    curve_rho: int = Field(1, ge=0, le=16, description="The contrast curve's neighbourhood radius (CBW's rho)")
    curve_step_us: int = Field(
        50, ge=1, le=100_000, description="The contrast curve's slide step", json_schema_extra={"unit": "us"}
    )
    handoff: Literal["visible_end", "track_end"] = Field(
        "visible_end",
        description=(
            "When an object's sample is handed on: as soon as its fully-visible span ends (the ROI starts to leave "
            "the sensor; later states follow as object updates), or when its track ends"
        ),
    )


class MeanShiftTracker(TrackerStage):
    """Mean-shift detection with Kalman-filtered centres and a fixed ROI per object.

    The per-packet work runs in numba kernels over a table of track slots
    (:mod:`._table`); Python only assembles the samples of tracks that ended.
    """

    name = "meanshift"
    summary = "Mean-shift + Kalman multi-object tracker with a fixed-size ROI per object"
    Config = MeanShiftConfig

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        self.reset()

    def reset(self) -> None:
        c = self.config
        self._T = np.zeros((c.max_tracks, _table.NCOL))
        self._ended = np.zeros((c.max_tracks, _table.EVENT.size))
        self._t_end = 0  # end of the last packet
        self._ids = np.array([1, 1, 0], np.int64)  # next uid, next object id, measurements dropped (table full)
        self._hist = np.zeros((1024, _table.HCOL))
        self._hn = 0
        # the kernels take these as plain tuples in the declared field order: numba's dispatcher
        # needs ~3 µs more per NamedTuple argument than per plain tuple (measured), on every packet
        self._tracks = tuple(TrackTables(self._T, self._ids, self._ended))
        self._log = EventColumns(
            np.zeros(1 << 16, np.uint16),
            np.zeros(1 << 16, np.uint16),
            np.zeros(1 << 16, np.int64),
            np.zeros(1 << 16, np.int8),
        )
        self._ln = 0
        self._frames: dict[int, list] = {}
        self._live = 0
        self._kernel: PacketTables | None = None  # built on the first packet
        self._kernel_args: tuple = ()  # the same, as a plain tuple
        self._lagged: dict[int, LaggedTrack] = {}  # placement = lagged: per live track (uid)
        self._next_advance = -(2**62)

    def on_config_changed(self) -> None:
        if self._T.shape[0] != self.config.max_tracks:
            self.reset()
        self._kernel = None
        self._fixed = None
        self._lagged.clear()  # placed with the old settings: a live track starts its lagged placement again

    def setup(self, context: StreamContext) -> None:
        super().setup(context)
        self.reset()

    @property
    def live_tracks(self) -> int:
        return int(self._T[:, _table.ALIVE].sum())

    @property
    def dropped_measurements(self) -> int:
        return int(self._ids[2])

    def _prepare(self, span_us: int):
        """The packet kernel's fixed inputs, built once per configuration and sensor.

        The density grid is zero between packets (the kernel zeroes the cells it
        used), and the time-weight table covers ages up to the longest packet
        seen so far (rebuilt, doubled, when a longer one comes).
        """
        c = self.config
        w, h = self.context.width, self.context.height
        old = self._kernel
        n = max(1024, old.time_weights.shape[0] if old is not None else 0)
        while n <= span_us:
            n *= 2
        lut = _density.time_weight_table(float(c.time_scale_us), n)
        if old is not None:
            self._kernel = old._replace(time_weights=lut)
            self._kernel_args = tuple(self._kernel)
            self._fixed = None
            return self._kernel
        gw = -(-w // c.cell_px)
        gh = -(-h // c.cell_px)
        self._kernel = PacketTables(
            self._params(),
            lut,
            _density.cell_table(w, h, c.cell_px),
            np.zeros((_density.GROWS, gw * gh)),
            np.zeros(gw * gh, np.int64),
        )
        self._kernel_args = tuple(self._kernel)
        self._fixed = None
        return self._kernel

    @property
    def _log(self) -> EventColumns:
        """The event log (its columns as the kernels take them: ``_log_args``)."""
        return self._event_log

    @_log.setter
    def _log(self, log: EventColumns) -> None:
        self._event_log = log
        self._log_args = tuple(log)
        self._log_len = log[0].shape[0]
        self._fixed = None  # the packet kernel's fixed arguments, rebuilt on the next packet (_make_room)

    def _reserve(self, n_events: int) -> None:
        """Make room in the logs for one more packet (compacting first, growing when that is not enough)."""
        C = self._T.shape[0]
        need_h = self._hn + C + 1  # at most one step per slot and packet
        need_e = self._ln + n_events * (self._live + 1)  # usual need; gather_into reports an overflow
        if need_h <= self._hist.shape[0] and need_e <= self._log[0].shape[0]:
            return
        self._compact()
        need_h = self._hn + C + 1
        if need_h > self._hist.shape[0] // 2:  # keep compaction amortised
            grown = np.zeros((max(2 * need_h, 2 * self._hist.shape[0]), _table.HCOL))
            grown[: self._hn] = self._hist[: self._hn]
            self._hist = grown
            self._fixed = None
        need_e = self._ln + n_events * (self._live + 1)
        if need_e > self._log[0].shape[0] // 2:
            self._grow_log(need_e)

    def _grow_log(self, need: int) -> None:
        """Give the event log room for ``need`` events (at least doubling it), keeping what it holds."""
        size = max(2 * need, 2 * self._log[0].shape[0])
        grown = (np.concatenate([a[: self._ln], np.zeros(size - self._ln, a.dtype)]) for a in self._log)
        self._log = EventColumns(*grown)

    def _compact(self) -> None:
        """Drop log rows of tracks that are gone or handed off (their samples are built)."""
        T = self._T
        alive = np.sort(T[(T[:, _table.ALIVE] != 0) & (T[:, _table.HANDOFF] == 0), _table.UID])
        lg = self._log
        self._hn, self._ln = _table.compact_logs(self._hist, self._hn, alive, lg.t, lg.x, lg.y, lg.p)

    def _params(self) -> np.ndarray:
        """The configuration as the parameter vector of the packet kernel (:data:`._layout.PARAMS`)."""
        c = self.config
        half = c.roi_size / 2.0
        bw = self._radius(c.bandwidth_px, c.roi_size / 3.0)
        return _layout.PARAMS.pack(
            w=self.context.width,
            h=self.context.height,
            cell=c.cell_px,
            tscale=c.time_scale_us,
            bw=bw,
            block=max(1, int(round(bw / c.cell_px))),
            seedmin=max(1, c.min_events // 4),
            half=half,
            merge=self._radius(c.merge_px, bw),
            radius=self._radius(c.support_radius_px, half),
            minev=c.min_events,
            maxit=c.max_iter,
            ext=c.extent_percentile if c.centre in ("extent", "silhouette") else 0.0,
            order=self._order,
            q=c.process_noise,
            r=c.measurement_px**2,
            gate=self._radius(c.gate_px, half),
            conf=c.confirmations,
            coast=c.max_coast_us,
            minlife=c.min_lifetime_us,
            vx0=c.initial_velocity_px_per_ms[0],
            vy0=c.initial_velocity_px_per_ms[1],
            vstd=c.initial_velocity_std,
            margin=c.margin_px,
            handoff=1.0 if c.handoff == "visible_end" else 0.0,
            exclude=self._radius(c.seed_exclusion_px, half),
            split=1.0 if c.split_touching else 0.0,
            span=1.0 if c.handoff_span == "object" else 0.0,
            objpx=c.object_px or 0.0,
            chord=1.0 if c.centre == "silhouette" else 0.0,
            outline=1.0 if c.touching_partition == "outline" else 0.0,
        )

    # processing --------------------------------------------------------------------
    def process(self, packet: Packet) -> list[ObjectSample]:
        ev = packet.events
        n = len(ev.t)
        if self._live == 0 and n < self.config.min_events:
            return []
        t_start, t_end = int(packet.t_start), int(packet.t_end)
        fixed = self._fixed
        # one test on the usual path (the sizes are those of the arrays in ``fixed``)
        if (
            fixed is None
            or t_end - t_start >= self._lut_len
            or self._hn + self._slots >= self._hist_len
            or self._ln + n * (self._live + 1) > self._log_len
        ):
            fixed = self._make_room(packet, n)
        ln0 = self._ln
        self._hn, n_end, ln, self._live = _track_packet_flat(
            ev.x, ev.y, ev.t, ev.p, t_start, t_end, self._hn, ln0, *fixed
        )
        while ln < 0:  # more events near tracks than the log had room for: grow it, hand them out again
            columns = (ev.x, ev.y, ev.t, ev.p)  # EventColumns, as a plain tuple
            self._grow_log(ln0 + n * (self._live + 1))
            P = self._kernel.params
            half = P[_layout.PHALF] + P[_layout.PMARGIN]
            ln = _table.gather_into(columns, self._T, half, self._hist, self._log_args, ln0)
        self._ln = ln
        self._t_end = t_end
        if packet.frames is not None and len(packet.frames):
            T = self._T
            for uid in T[(T[:, _table.ALIVE] != 0) & (T[:, _table.HANDOFF] == 0), _table.UID].astype(np.int64):
                self._frames.setdefault(int(uid), []).extend(zip(packet.frames.t.tolist(), packet.frames.images))
        updates = self.context.updates if self.context is not None and self.context.updates.wanted else None
        if updates is not None:
            self._publish_updates(updates, t_end)
        if not n_end:
            if self.config.placement == "lagged" and t_end >= self._next_advance:
                self._advance_lagged(t_end)
            return []
        done = []
        for row in self._ended[:n_end]:
            uid, kind = int(row[_table.E_UID]), row[_table.E_KIND]
            if kind != _table.EMIT and kind != _table.HANDOFF_NOW:
                self._lagged.pop(uid, None)
            if kind == _table.DROPPED:
                self._frames.pop(uid, None)
            elif kind == _table.GONE:
                if updates is not None:
                    updates.publish(
                        ObjectUpdate(
                            self._state(row, _table.E_OID, _table.E_T, _table.E_STATE, _table.E_COV), final=True
                        )
                    )
            else:  # EMIT or HANDOFF_NOW
                state = self._state(row, _table.E_OID, _table.E_T, _table.E_STATE, _table.E_COV)
                done.append(self._build(uid, state, self._frames.pop(uid, []), t_end))
        return done

    def _make_room(self, packet: Packet, n: int) -> tuple:
        """Before a packet of ``n`` events: the kernel's tables for its span, room in the logs, and the packet
        kernel's fixed arguments (:func:`._table.track_packet_flat`: the tables, the track state, the history and
        the event log, flat), with the array sizes :meth:`process` checks."""
        t_start, t_end = int(packet.t_start), int(packet.t_end)
        kernel = self._kernel
        if kernel is None or t_end - t_start >= kernel.time_weights.shape[0]:
            if self.context is None:
                ev = packet.events
                self.setup(StreamContext(ev.width, ev.height))
            self._prepare(t_end - t_start)
        if self._hn + self._T.shape[0] >= self._hist.shape[0] or self._ln + n * (self._live + 1) > self._log_len:
            self._reserve(n)
        fixed = self._fixed
        if fixed is None:
            fixed = self._fixed = (*self._kernel_args, *self._tracks, self._hist, *self._log_args)
            self._lut_len = self._kernel.time_weights.shape[0]
            self._slots = self._T.shape[0]
            self._hist_len = self._hist.shape[0]
        return fixed

    def _state(
        self,
        row: np.ndarray,
        oid: int = _table.OID,
        t: int = _table.TF,
        state: int = _table.STATE,
        cov: int = _table.COV,
    ) -> TrackState:
        """The filtered state in ``row``: a track table row, or (with the columns named) an event row."""
        s = row[state : state + 6]
        cov_ = row[cov : cov + 18].reshape(2, 3, 3).copy()
        if self.config.motion_model == "cv":  # the acceleration slots are unused
            cov_[:, 2, :] = 0.0
            cov_[:, :, 2] = 0.0
            ax = ay = 0.0
        else:
            ax, ay = float(s[2]), float(s[5])
        return TrackState(
            int(row[oid]), float(row[t]), float(s[0]), float(s[3]), float(s[1]), float(s[4]), ax, ay, cov_
        )

    def _publish_updates(self, updates, t_end: int) -> None:
        """One update per live track handed off before this packet (the state after this packet's step)."""
        T = self._T
        for k in np.flatnonzero(
            (T[:, _table.ALIVE] != 0) & (T[:, _table.HANDOFF] != 0) & (T[:, _table.HANDOFF] < t_end)
        ):
            updates.publish(ObjectUpdate(self._state(T[k])))

    def _advance_lagged(self, t_end: int) -> None:
        """placement = lagged: fix the live tracks' nodes that are old enough and place their events."""
        c = self.config
        self._next_advance = t_end + c.placement_every_us
        live = live_uids(self._T).tolist()
        for uid in set(self._lagged) - set(live):  # a track that ended unreported (reset slots)
            del self._lagged[uid]
        lg = self._log
        log = (lg.t, lg.x, lg.y, lg.p)
        for uid in live:
            lagged = self._lagged.get(uid)
            if lagged is None:
                lagged = self._lagged[uid] = self._new_lagged(uid)
            lagged.advance(self._hist, self._hn, log, t_end)
            if uid in self._frames:
                lagged.crop(self._frames[uid])

    def _new_lagged(self, uid: int) -> LaggedTrack:
        c = self.config
        curve = None
        if c.curve_window_us is not None:
            curve = CurveBuilder(c.roi_size, c.curve_window_us, c.curve_rho, c.curve_step_us)
        sensor = (self.context.width, self.context.height)
        return LaggedTrack(uid, c.roi_size, sensor, c.placement_lag_us, self._order, c.process_noise, curve)

    @property
    def _order(self) -> int:
        """Entries per axis of the Kalman state: position, velocity (and acceleration for ``ca``)."""
        return 2 if self.config.motion_model == "cv" else 3

    def _radius(self, value, default):
        return float(value) if value is not None else default

    def _build(self, uid: int, state: TrackState, frames, handoff_us: int) -> ObjectSample:
        """The sample of track ``uid`` from its history so far; ``state`` is its filtered state now."""
        c = self.config
        hist = self._hist
        rows = _table.track_rows(hist, self._hn, float(uid))
        order = self._order
        lg = self._log
        lagged = None
        if c.placement == "lagged":
            lagged = self._lagged.pop(uid, None) or self._new_lagged(uid)
            ts, states = lagged.finish(hist, rows, (lg.t, lg.x, lg.y, lg.p))

            def roi_events(tt, cx, cy):
                return lagged.placed()  # placed with these nodes (lagged.py)

            frames = frames[lagged.frames_seen :]  # the others are cropped
        else:
            ts, states = _table.smooth_rows(hist, rows, order, c.process_noise)

            def roi_events(tt, cx, cy):
                return roi_events_from_log(hist, rows, lg.t, lg.x, lg.y, lg.p, tt, cx, cy, c.roi_size)

        sample = build_sample(
            state.object_id,
            c.roi_size,
            (self.context.width, self.context.height),
            ts,
            states,
            roi_events,
            frames,
            self.context.source if self.context else None,
        )
        if lagged is not None and lagged.crops:
            last = [sample.frames] if sample.frames is not None else []
            sample.frames = Frames.concatenate([*lagged.crops, *last])
        sample.handoff_us = int(handoff_us)
        sample.handoff_state = state
        sample.features["motion_model"] = c.motion_model  # the sorter extrapolates with the same model
        if lagged is not None and lagged.curve is not None:
            ev = sample.events
            sample.features[CONTRAST_CURVE_KEY] = lagged.curve.curve(ev.t, ev.x, ev.y, ev.p, sample_span(sample))
        return sample

    def finish(self) -> list[ObjectSample]:
        c = self.config
        out = []
        T = self._T
        updates = self.context.updates if self.context is not None and self.context.updates.wanted else None
        for k in np.flatnonzero(T[:, _table.ALIVE] != 0):
            uid = int(T[k, _table.UID])
            frames = self._frames.pop(uid, [])
            if T[k, _table.HANDOFF] != 0:
                if updates is not None:
                    updates.publish(ObjectUpdate(self._state(T[k]), final=True))
                continue
            ok = (
                T[k, _table.HITS] >= c.confirmations
                and T[k, _table.OID] > 0
                and T[k, _table.LAST_HIT] - T[k, _table.T_FIRST] >= c.min_lifetime_us
            )
            if ok:
                out.append(self._build(uid, self._state(T[k]), frames, self._t_end))
        self.reset()
        return out
