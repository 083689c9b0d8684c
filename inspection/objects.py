"""What the tracker hands on: object samples, and what classifiers and sorters produce: decisions."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .events import Events, Frames

#: Columns of :attr:`ObjectSample.track`.
TRACK_COLUMNS = ("t_us", "x_px", "y_px", "vx_px_per_ms", "vy_px_per_ms")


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


class TrackState(NamedTuple):
    """Where an object is and how it moves at one instant: what a sorter predicts from.

    The same record as the tracker's early hand-off publishes (tracking2): units
    are pixels, px/ms, px/ms², time in µs; the accelerations are 0 for a
    constant-velocity state. ``covariance`` (2, 3, 3) — per axis the covariance
    of (position, velocity, acceleration) — is None when not known (a fitted state).
    """

    object_id: int
    t_us: float
    x_px: float
    y_px: float
    vx_px_per_ms: float
    vy_px_per_ms: float
    ax_px_per_ms2: float = 0.0
    ay_px_per_ms2: float = 0.0
    covariance: np.ndarray | None = None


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
    """

    object_id: int
    source: str | None
    t_start_us: int
    t_end_us: int
    window_us: tuple[int, int] | None
    n_events: int
    state: TrackState

    @property
    def window_end_us(self) -> int:
        """End of the chosen window (the object's end when no window was chosen)."""
        return int(self.window_us[1]) if self.window_us is not None else int(self.t_end_us)

    @classmethod
    def from_sample(cls, sample: ObjectSample, model: str | None = None) -> ObjectSummary:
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
        whole track.
        """
        tr = sample.track
        model = model or sample.features.get("motion_model") or "cv"
        fv = sample.fully_visible_us
        if fv is not None:
            inside = tr[(tr[:, 0] >= fv[0]) & (tr[:, 0] <= fv[1])]
            if inside.shape[0] >= 3:
                tr = inside
        deg = 2 if model == "ca" else 1
        oid = int(sample.object_id)
        if tr.shape[0] == 0:
            st = TrackState(oid, float(sample.t_end_us), float("nan"), float("nan"), 0.0, 0.0)
        elif tr.shape[0] <= deg:
            last = tr[-1]
            st = TrackState(oid, float(last[0]), float(last[1]), float(last[2]), float(last[3]), float(last[4]))
        else:
            t_ref = float(tr[-1, 0])
            tm = (tr[:, 0] - t_ref) / 1000.0
            px = np.polyfit(tm, tr[:, 1], deg)
            py = np.polyfit(tm, tr[:, 2], deg)
            if deg == 1:
                st = TrackState(oid, t_ref, float(px[1]), float(py[1]), float(px[0]), float(py[0]))
            else:
                st = TrackState(oid, t_ref, float(px[2]), float(py[2]), float(px[1]), float(py[1]),
                                float(2 * px[0]), float(2 * py[0]))
        return cls(sample.object_id, sample.source, int(sample.t_start_us), int(sample.t_end_us),
                   tuple(sample.window_us) if sample.window_us is not None else None, int(sample.n_events), st)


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
