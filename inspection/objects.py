"""What the tracker hands on: object samples, and what classifiers and sorters produce: decisions."""

from __future__ import annotations

from dataclasses import dataclass, field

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
