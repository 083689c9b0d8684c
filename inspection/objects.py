"""What the tracker hands on: object samples, and what classifiers and sorters produce: decisions."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .events import Events, Frames

#: Columns of :attr:`ObjectSample.track`.
TRACK_COLUMNS = ("t_us", "x_px", "y_px", "vx_px_per_ms", "vy_px_per_ms")


class TrackState(NamedTuple):
    """One filtered (not smoothed) state of an object's track, as the tracker knew it at ``t_us``.

    Positions are the ROI centre on the sensor (pixel ``x`` has its centre at
    ``x``); time in the derivatives is in ms. ``covariance[a]`` is the 3 × 3
    covariance of (position, velocity, acceleration) on axis ``a`` (0: x, 1: y);
    with a constant-velocity model the acceleration and its row and column are 0.
    """

    object_id: int
    t_us: float
    x_px: float
    y_px: float
    vx_px_per_ms: float
    vy_px_per_ms: float
    ax_px_per_ms2: float = 0.0
    ay_px_per_ms2: float = 0.0
    #: None when not known; a state fitted to track rows carries the fit's (:mod:`~evsort.inspection.track_fit`)
    covariance: np.ndarray | None = None

    def position_at(self, t_us: float) -> tuple[float, float]:
        """Centre extrapolated to ``t_us`` with the state's velocity and acceleration."""
        dt = (t_us - self.t_us) / 1000.0
        return (
            self.x_px + self.vx_px_per_ms * dt + 0.5 * self.ax_px_per_ms2 * dt * dt,
            self.y_px + self.vy_px_per_ms * dt + 0.5 * self.ay_px_per_ms2 * dt * dt,
        )


@dataclass
class ObjectUpdate:
    """A later state of an object whose sample was already handed on; ``final`` when its track ended."""

    state: TrackState
    final: bool = False

    @property
    def object_id(self) -> int:
        return self.state.object_id


class ObjectUpdates:
    """Where a tracker publishes :class:`ObjectUpdate` s and later stages (sorters) subscribe to them.

    One per stream (:attr:`~evsort.inspection.stages.StreamContext.updates`). A
    subscriber is called synchronously from inside the tracker's ``process``, so
    it must be quick and must not raise.
    """

    def __init__(self) -> None:
        self._subscribers: list[Callable[[ObjectUpdate], None]] = []

    def subscribe(self, fn: Callable[[ObjectUpdate], None]) -> None:
        """Call ``fn(update)`` for every update from now on (subscribing twice is once)."""
        if fn not in self._subscribers:
            self._subscribers.append(fn)

    def unsubscribe(self, fn: Callable[[ObjectUpdate], None]) -> None:
        if fn in self._subscribers:
            self._subscribers.remove(fn)

    @property
    def wanted(self) -> bool:
        """Whether anyone listens (trackers skip building updates otherwise)."""
        return bool(self._subscribers)

    def publish(self, update: ObjectUpdate) -> None:
        for fn in self._subscribers:
            fn(update)


@dataclass
class ObjectSample:
    """One object seen by the camera, cut out in its own region of interest.

    Attributes
    ----------
    object_id : int
        Unique within its recording.
    roi_size : int
        Side of the square ROI in pixels.
    events : Events
        The object's events with ``x, y`` relative to the ROI's top-left corner at
        each event's time (motion-compensated); sensor size ``roi_size x roi_size``;
        ``t`` absolute µs.
    t_start_us, t_end_us : int
        First and last time the object was seen.
    fully_visible_us : (int, int) or None
        Span in which the ROI lies wholly inside the sensor.
    track : ndarray, shape (n, 5), float64
        Rows of ``TRACK_COLUMNS``: time, ROI centre on the sensor, velocity in px/ms.
    frames : Frames or None
        Intensity frames cropped to the ROI.
    label : str or None
        Class name when known (ground truth, user label, or classifier output).
    source : str or None
        Recording the sample came from.
    sensor_size : (int, int)
        The original sensor.
    window_us : (int, int) or None
        The span a windowing stage picked.
    features : dict
        Representations computed by later stages, by stage name.
    handoff_us : int or None
        Stream time at which the tracker handed the sample on: the end of the
        packet in which the ROI started to leave the sensor (early hand-off), or
        the packet in which the track ended; None from trackers that do not say.
    handoff_state : TrackState or None
        The track's filtered state at the hand-off; later states come as
        :class:`ObjectUpdate` s (see :class:`ObjectUpdates`).
    """

    object_id: int
    roi_size: int
    events: Events
    t_start_us: int
    t_end_us: int
    track: np.ndarray
    fully_visible_us: tuple[int, int] | None = None
    frames: Frames | None = None
    label: str | None = None
    source: str | None = None
    sensor_size: tuple[int, int] = (0, 0)
    window_us: tuple[int, int] | None = None
    features: dict = field(default_factory=dict)
    handoff_us: int | None = None
    handoff_state: TrackState | None = None

    def __post_init__(self):
        self.track = np.asarray(self.track, dtype=np.float64).reshape(-1, len(TRACK_COLUMNS))

    @property
    def n_events(self) -> int:
        return len(self.events)

    def windowed_events(self) -> Events:
        """Events inside :attr:`window_us` (all events when no window was picked)."""
        if self.window_us is None:
            return self.events
        return self.events.time_slice(self.window_us[0], self.window_us[1])


@dataclass
class ObjectSummary:
    """What a sorter and the result sinks need of one object, without its events (bounded memory).

    This is the sorter's whole input besides the class: a tracker's early
    hand-off can build one straight from its live track state, and
    :meth:`from_sample` builds one from a finished :class:`ObjectSample`.

    Attributes
    ----------
    object_id : int
    source : str or None
    t_start_us, t_end_us : int
        First and last time the object was seen.
    window_us : (int, int) or None
        The span the classifier looked at (None: the whole object).
    n_events : int
    state : TrackState
        The track state the sorter predicts from, at its own time.
    fit_rows : ndarray, shape (n, 3), or None
        The track rows (t µs, x px, y px) ``state`` was fitted to: the sorter refits
        them with the tracker's later states (and lets them go once it stops).
    half_extent_px : float or None
        Half the object's own length along its motion (2nd–98th percentile of its
        events): how far inside the view its centre must be for all of it to be seen.
    """

    object_id: int
    source: str | None
    t_start_us: int
    t_end_us: int
    window_us: tuple[int, int] | None
    n_events: int
    state: TrackState
    fit_rows: np.ndarray | None = field(default=None, repr=False, compare=False)
    half_extent_px: float | None = None

    @property
    def window_end_us(self) -> int:
        """End of the chosen window (the object's end when no window was chosen)."""
        return int(self.window_us[1]) if self.window_us is not None else int(self.t_end_us)

    @classmethod
    def from_sample(cls, sample: ObjectSample, model: str | None = None, extent: bool = True) -> ObjectSummary:
        """Summary of a finished sample, with the track state fitted over its fully-visible span.

        An object entering or leaving the view shows only part of itself, so its
        measured centre lags and its speed reads low; the whole object is seen
        only in the fully-visible span. The state is a least-squares polynomial
        fitted to the track rows of that span — a straight line per axis for
        constant velocity (``model="cv"``), a parabola for constant acceleration
        (``"ca"``) — evaluated at the span's last row. Fitting the whole span
        rather than taking the Kalman state of one row averages the centre's
        jitter out (on the bundled demos the crossing 100 px past the view comes
        within 0.5 ms of the truth this way, ~1 ms with the last row's state).
        ``model`` defaults to the sample's ``features["motion_model"]`` (the
        tracker's), else ``"cv"``. Samples without a fully-visible span use their
        whole track. The state carries the fit's covariance
        (:func:`~evsort.inspection.track_fit.fit_state`). ``extent=False`` leaves
        :attr:`half_extent_px` to be measured later (:meth:`measure_extent`): the
        runner does so after the decision, which does not need it.
        """
        from .track_fit import fit_state, rows_in_span

        tr = sample.track
        model = model or sample.features.get("motion_model") or "cv"
        fv = sample.fully_visible_us
        if fv is not None:
            i0, i1, together = rows_in_span(tr[:, 0], fv[0], fv[1])
            if i1 - i0 >= 3 or not together:
                inside = tr[i0:i1] if together else tr[(tr[:, 0] >= fv[0]) & (tr[:, 0] <= fv[1])]
                if inside.shape[0] >= 3:
                    tr = inside
        deg = 2 if model == "ca" else 1
        oid = int(sample.object_id)
        if tr.shape[0] == 0:
            st = TrackState(oid, float(sample.t_end_us), float("nan"), float("nan"), 0.0, 0.0)
        else:
            st = fit_state(tr, deg, oid)
        return cls(
            sample.object_id,
            sample.source,
            int(sample.t_start_us),
            int(sample.t_end_us),
            tuple(sample.window_us) if sample.window_us is not None else None,
            int(sample.n_events),
            st,
            np.ascontiguousarray(tr[:, :3]) if tr.shape[0] else None,
            _half_extent_px(sample, st) if extent else None,
        )

    def measure_extent(self, sample: ObjectSample) -> None:
        """Fill :attr:`half_extent_px` from the sample's events (when :meth:`from_sample` left it out)."""
        self.half_extent_px = _half_extent_px(sample, self.state)


def _half_extent_px(sample: ObjectSample, state: TrackState) -> float | None:
    """Half the object's length along its velocity, from the spread of its (motion-compensated) events."""
    ev = sample.events
    speed = float(np.hypot(state.vx_px_per_ms, state.vy_px_per_ms))
    if len(ev) < 10 or not np.isfinite(speed) or speed <= 0:
        return None
    ux, uy = state.vx_px_per_ms / speed, state.vy_px_per_ms / speed
    step = max(1, len(ev) // 4096)  # a few thousand events give the percentiles to a pixel
    c = sample.roi_size / 2.0
    along = (ev.x[::step] - c) * ux + (ev.y[::step] - c) * uy
    lo, hi = _percentiles(along, 2.0, 98.0)
    return float(max(-lo, hi))


def _percentiles(a: np.ndarray, q_lo: float, q_hi: float) -> tuple[float, float]:
    """``np.percentile(a, (q_lo, q_hi))`` (linear interpolation) from one partial sort.

    :func:`numpy.percentile` costs ~4x this on a few thousand values (its per-call
    set-up); it sits on the decision's path (:meth:`ObjectSummary.from_sample`).
    """
    n = a.shape[0]
    pos = [q / 100.0 * (n - 1) for q in (q_lo, q_hi)]
    idx = sorted({min(int(p) + k, n - 1) for p in pos for k in (0, 1)})
    part = np.partition(a, idx)
    out = []
    for p in pos:
        i = int(p)
        lo, hi, t = float(part[i]), float(part[min(i + 1, n - 1)]), p - i
        d = hi - lo  # numpy's _lerp: from the nearer end, so the result never leaves [lo, hi]
        out.append(hi - d * (1.0 - t) if t >= 0.5 else lo + d * t)
    return out[0], out[1]


@dataclass
class Decision:
    """A classifier's verdict on one object and, once a sorter has seen it, the action to take.

    ``action`` is ``"eject"``, ``"pass"`` or ``"unsure"``; ``actuate_at_us`` and
    ``nozzle`` say when and where the actuator acts; ``latency_us`` is the time from
    the object's last useful event to the decision.

    The ``eject`` sorter also sets ``action`` to ``"late"`` (the object reaches the
    line, or its valve would have to open, before the decision) or ``"no_crossing"``
    (its predicted path never meets the line), and fills the crossing, the
    nozzles and both latencies:

    * ``stream_latency_us``: decision time in the stream's clock − end of the object's window;
    * ``processing_latency_us``: wall-clock time from the arrival of the packet
      that closed the window to the decision.

    ``object`` is the object's summary (track state included); the runner fills
    it from the sample when the classifier did not.
    """

    object_id: int
    label: str | None
    confidence: float
    scores: dict[str, float] = field(default_factory=dict)
    action: str | None = None
    actuate_at_us: int | None = None
    nozzle: int | None = None
    latency_us: int | None = None
    t_decision_us: int | None = None
    source: str | None = None
    extra: dict = field(default_factory=dict)
    object: ObjectSummary | None = None
    cross_t_us: float | None = None
    cross_x_px: float | None = None
    cross_y_px: float | None = None
    nozzles: tuple[int, ...] = ()
    stream_latency_us: float | None = None
    processing_latency_us: float | None = None
    #: 0 for the first decision on an object; k for its k-th refinement (the sorter's correction record)
    revision: int = 0
