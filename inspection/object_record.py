"""What stays of an object once its events are gone: a small record for tables, scores and the GUI.

A tracker hands on each object as an :class:`~evsort.inspection.objects.ObjectSample`
carrying all its events (a few MB for a large object). A front end that must list or
score every object of a long recording writes the sample (or hands it to the next
stage), keeps an :class:`ObjectRecord` and lets the sample go, so its memory grows by
a few kB per object instead of by the object's events.

The record keeps the object's identity, times, fully-visible span, event count and a
bounded copy of its track: at most ``max_track_points`` rows, picked by a fixed
stride from the tracker's rows (one per ms), the last row always kept. Quantities
that need the whole track (the mean velocity) are computed from the full track
when the record is made.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .objects import TRACK_COLUMNS, ObjectSample

__all__ = ["ObjectRecord", "MAX_TRACK_POINTS", "bounded_track"]

#: Track rows an :class:`ObjectRecord` keeps at most by default (256 rows = 10 kB).
MAX_TRACK_POINTS = 256


def bounded_track(track: np.ndarray, max_points: int = MAX_TRACK_POINTS) -> np.ndarray:
    """At most ``max_points`` rows of ``track``: every k-th row from the first, plus the last one.

    A track that fits is returned as a copy, unchanged. ``max_points`` below 2 counts as 2
    (the first and the last row).
    """
    track = np.asarray(track, dtype=np.float64).reshape(-1, len(TRACK_COLUMNS))
    n = track.shape[0]
    max_points = max(2, int(max_points))
    if n <= max_points:
        return track.copy()
    stride = -(-(n - 1) // (max_points - 1))  # ceil: the rows 0, k, 2k, ... then the last stay within the budget
    idx = np.arange(0, n - 1, stride)
    return np.ascontiguousarray(np.concatenate([track[idx], track[-1:]]))


@dataclass(frozen=True)
class ObjectRecord:
    """The small per-object summary front ends keep instead of an :class:`ObjectSample`.

    Make one with :meth:`from_sample`. Records are immutable; :meth:`with_label`
    returns a relabelled copy.

    Attributes
    ----------
    object_id : int
        The tracker's id, unique within the recording.
    t_start_us, t_end_us : int
        First and last time the object was seen.
    fully_visible_us : (int, int) or None
        Span in which the ROI lay wholly inside the sensor.
    n_events : int
        Events of the sample.
    track : ndarray, shape (k, 5), float64
        At most ``max_track_points`` rows of ``TRACK_COLUMNS`` (see :func:`bounded_track`).
    track_rows : int
        Rows of the sample's full track (``k < track_rows`` when it was decimated).
    mean_velocity_px_per_ms : (float, float)
        Mean of the full track's velocity columns; ``(0.0, 0.0)`` without a track.
    roi_size : int
        Side of the square ROI in pixels.
    sensor_size : (int, int)
        The sensor the object was seen on.
    label : str or None
        Class name when known.
    source : str or None
        Recording the sample came from.
    window_us : (int, int) or None
        The span a windowing stage picked.
    handoff_us : int or None
        Stream time at which the tracker handed the sample on (an early hand-off,
        before the track ended); None when the sample does not say.
    """

    object_id: int
    t_start_us: int
    t_end_us: int
    fully_visible_us: tuple[int, int] | None
    n_events: int
    track: np.ndarray
    track_rows: int
    mean_velocity_px_per_ms: tuple[float, float]
    roi_size: int
    sensor_size: tuple[int, int] = (0, 0)
    label: str | None = None
    source: str | None = None
    window_us: tuple[int, int] | None = None
    handoff_us: int | None = None

    @classmethod
    def from_sample(cls, sample: ObjectSample, max_track_points: int = MAX_TRACK_POINTS) -> ObjectRecord:
        """The record of ``sample``; keeps no reference to its events, frames or features.

        Parameters
        ----------
        sample : ObjectSample
            A finished (or early handed-on) object.
        max_track_points : int
            Track rows kept at most (see :func:`bounded_track`).
        """
        tr = np.asarray(sample.track, dtype=np.float64).reshape(-1, len(TRACK_COLUMNS))
        if tr.shape[0]:
            v = tr[:, 3:5].mean(axis=0)
            mean_v = (float(v[0]), float(v[1]))
        else:
            mean_v = (0.0, 0.0)
        fv = sample.fully_visible_us
        win = sample.window_us
        handoff = getattr(sample, "handoff_us", None)  # set by trackers that hand on early
        return cls(
            object_id=int(sample.object_id),
            t_start_us=int(sample.t_start_us),
            t_end_us=int(sample.t_end_us),
            fully_visible_us=(int(fv[0]), int(fv[1])) if fv is not None else None,
            n_events=int(sample.n_events),
            track=bounded_track(tr, max_track_points),
            track_rows=int(tr.shape[0]),
            mean_velocity_px_per_ms=mean_v,
            roi_size=int(sample.roi_size),
            sensor_size=(int(sample.sensor_size[0]), int(sample.sensor_size[1])),
            label=sample.label,
            source=sample.source,
            window_us=(int(win[0]), int(win[1])) if win is not None else None,
            handoff_us=int(handoff) if handoff is not None else None,
        )

    @property
    def track_decimated(self) -> bool:
        """Whether :attr:`track` holds fewer rows than the sample's track had."""
        return self.track.shape[0] < self.track_rows

    @property
    def nbytes(self) -> int:
        """Approximate memory the record holds (its track array and a fixed part)."""
        return int(self.track.nbytes) + 400

    def with_label(self, label: str | None) -> ObjectRecord:
        """A copy with another label."""
        return replace(self, label=label)

    def centre_at(self, t_us: float) -> tuple[float, float, float, float]:
        """ROI centre and velocity (px/ms) at ``t_us``, interpolated along the kept track (NaN, 0 without one)."""
        tr = self.track
        if tr.shape[0] == 0:
            return float("nan"), float("nan"), 0.0, 0.0
        t = tr[:, 0]
        return tuple(float(np.interp(t_us, t, tr[:, k])) for k in (1, 2, 3, 4))  # type: ignore[return-value]
