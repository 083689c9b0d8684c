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
    ax_px_per_ms2: float
    ay_px_per_ms2: float
    covariance: np.ndarray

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
class Decision:
    """A classifier's verdict on one object and, once a sorter has seen it, the action to take.

    ``action`` is ``"eject"``, ``"pass"`` or ``"unsure"``; ``actuate_at_us`` and
    ``nozzle`` say when and where the actuator acts; ``latency_us`` is the time from
    the object's last useful event to the decision.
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
