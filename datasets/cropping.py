"""Cut labelled object samples out of a recording whose ground-truth tracks are known.

For every truth object, the events inside the square ROI centred on the object's
track (interpolated at each event's own time) are kept and re-expressed relative
to the ROI's top-left corner: the object's lateral motion is removed
("motion-compensated" events), which is what the tracker does on real data.
Intensity frames are cropped to the ROI at the frame's mid-exposure time.

Geometry
--------
Pixel ``x`` has its centre at coordinate ``x``; the track gives the object's
centre ``cx`` in the same coordinates. The ROI's left column is
``ceil(cx - roi/2)`` and an event at column ``x`` lands in ROI column
``x - ceil(cx - roi/2)`` (kept when in ``[0, roi)``) — the nearest of the ROI's
pixel centres, which sit symmetrically around ``cx``. Rows alike. Frames are cut
with the same corner, so events and frames of a sample share their pixel grid.

The recording is streamed: an object is buffered only between its first and
last time in view, so memory holds the live objects, not the recording.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Iterator

import numba
import numpy as np

from evsort.inspection.errors import ConfigError
from evsort.inspection.events import (
    P_DTYPE,
    T_DTYPE,
    XY_DTYPE,
    Events,
    Frames,
    RecordingChunk,
)
from evsort.inspection.objects import ObjectSample

#: Tolerance on the ROI corner so a centre computed as 24.999999 still snaps to 25.
_CORNER_EPS = 1e-6
_SPANS = ("in_view", "fully_visible")


@numba.njit(cache=True, nogil=True)
def _centre_at(tq, track_t, track_c, j):
    """Track coordinate at time ``tq`` by linear interpolation from segment ``j`` (clamped at the ends)."""
    m = track_t.shape[0]
    if tq <= track_t[0]:
        return track_c[0]
    if tq >= track_t[m - 1]:
        return track_c[m - 1]
    t0 = track_t[j]
    t1 = track_t[j + 1]
    w = (tq - t0) / (t1 - t0)
    return track_c[j] + w * (track_c[j + 1] - track_c[j])


@numba.njit(cache=True, nogil=True)
def roi_select(t, x, y, track_t, track_x, track_y, roi, out_index, out_x, out_y):
    """Select the events inside a moving square ROI and give their ROI coordinates.

    Parameters
    ----------
    t, x, y : ndarray
        Event columns, ``t`` non-decreasing.
    track_t, track_x, track_y : ndarray of float64
        The ROI centre over time (``track_t`` increasing, at least one point).
    roi : int
        Side of the ROI.
    out_index : ndarray of int64, out_x, out_y : ndarray of uint16
        Outputs, at least as long as ``t``.

    Returns
    -------
    int
        Number of selected events: ``out_index[:n]`` are their positions in the
        input, ``out_x[:n]``, ``out_y[:n]`` their ROI coordinates.
    """
    m = track_t.shape[0]
    half = roi / 2.0
    j = 0
    n = 0
    for i in range(t.shape[0]):
        ti = float(t[i])
        while j + 2 < m and track_t[j + 1] <= ti:
            j += 1
        cx = _centre_at(ti, track_t, track_x, j)
        cy = _centre_at(ti, track_t, track_y, j)
        kx = np.int64(x[i]) - np.int64(math.ceil(cx - half - 1e-6))
        ky = np.int64(y[i]) - np.int64(math.ceil(cy - half - 1e-6))
        if kx >= 0 and kx < roi and ky >= 0 and ky < roi:
            out_index[n] = i
            out_x[n] = kx
            out_y[n] = ky
            n += 1
    return n


def roi_corner(cx: float, cy: float, roi: int) -> tuple[int, int]:
    """Sensor pixel of the ROI's top-left corner for a centre ``(cx, cy)``."""
    half = roi / 2.0
    return int(math.ceil(cx - half - _CORNER_EPS)), int(math.ceil(cy - half - _CORNER_EPS))


def crop_image(image: np.ndarray, left: int, top: int, roi: int) -> np.ndarray:
    """The ``roi x roi`` window of ``image`` at ``(left, top)``; pixels off the sensor are 0."""
    h, w = image.shape[:2]
    out = np.zeros((roi, roi, *image.shape[2:]), dtype=image.dtype)
    x0, y0 = max(left, 0), max(top, 0)
    x1, y1 = min(left + roi, w), min(top + roi, h)
    if x1 > x0 and y1 > y0:
        out[y0 - top : y1 - top, x0 - left : x1 - left] = image[y0:y1, x0:x1]
    return out


def track_with_velocity(track: np.ndarray) -> np.ndarray:
    """Rows ``(t_us, x, y)`` → rows ``(t_us, x, y, vx, vy)`` with velocities in px/ms.

    Velocities are finite differences (central inside, one-sided at the ends);
    a single point gets velocity 0.
    """
    track = np.asarray(track, dtype=np.float64).reshape(-1, 3)
    out = np.zeros((track.shape[0], 5))
    out[:, :3] = track
    if track.shape[0] >= 2:
        t_ms = track[:, 0] / 1000.0
        out[:, 3] = np.gradient(track[:, 1], t_ms)
        out[:, 4] = np.gradient(track[:, 2], t_ms)
    return out


def roi_fully_visible(track: np.ndarray, roi: int, sensor_size: tuple[int, int]) -> tuple[int, int] | None:
    """Longest span of track times in which the ROI lies wholly on the sensor, or None."""
    if not len(track):
        return None
    half = roi / 2.0
    left = np.ceil(track[:, 1] - half - _CORNER_EPS)
    top = np.ceil(track[:, 2] - half - _CORNER_EPS)
    w, h = sensor_size
    inside = (left >= 0) & (left + roi <= w) & (top >= 0) & (top + roi <= h)
    if not inside.any():
        return None
    # longest run of True
    padded = np.concatenate(([False], inside, [False])).astype(np.int8)
    d = np.diff(padded)
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    k = int(np.argmax(ends - starts))
    return int(track[starts[k], 0]), int(track[ends[k] - 1, 0])


@dataclass
class _Live:
    """An object between its first and last time in view, with what was cut so far."""

    truth: dict
    t0: int
    t1: int
    track: np.ndarray  # (n, 3): t_us, x, y within [t0, t1]
    parts: list = field(default_factory=list)
    frames_t: list = field(default_factory=list)
    frames_img: list = field(default_factory=list)
    frames_exp: list = field(default_factory=list)


def _prepare(obj: dict, span: str, roi: int, sensor: tuple[int, int]) -> _Live | None:
    if not isinstance(obj, dict) or "id" not in obj:
        raise ConfigError(f"ground-truth object {obj!r:.60} has no 'id'")
    raw = obj.get("track")
    try:
        track = np.asarray(raw if raw is not None else [], dtype=np.float64)
        if track.size and (track.ndim != 2 or track.shape[1] != 3):
            raise ValueError
        track = track.reshape(-1, 3)
        view = obj.get("t_in_view_us")
        if view is not None:
            a, b = (int(v) for v in view)
    except (TypeError, ValueError):
        raise ConfigError(
            f"ground-truth object {obj['id']}: track rows must be [t_us, x_px, y_px] and t_in_view_us [a, b]"
        ) from None
    if not len(track) or view is None:
        return None
    order = np.argsort(track[:, 0], kind="stable")
    track = track[order]
    if span == "fully_visible":
        fv = roi_fully_visible(track[(track[:, 0] >= a) & (track[:, 0] <= b)], roi, sensor)
        if fv is None:
            return None
        a, b = max(a, fv[0]), min(b, fv[1])
    a, b = max(a, int(math.ceil(track[0, 0]))), min(b, int(track[-1, 0]))
    if b < a:
        return None
    # keep the rows inside [a, b] plus one neighbour on each side, so interpolation
    # anywhere in the span uses the same segments as on the full track
    lo = max(int(np.searchsorted(track[:, 0], a, side="right")) - 1, 0)
    hi = min(int(np.searchsorted(track[:, 0], b, side="left")) + 1, len(track))
    return _Live(truth=obj, t0=a, t1=b, track=track[lo:hi])


def crop_objects(
    chunks: Iterable[RecordingChunk],
    truth: dict,
    roi_size: int,
    *,
    source: str | None = None,
    span: str = "in_view",
    min_events: int = 0,
    finish_lag_us: int = 50_000,
) -> Iterator[ObjectSample]:
    """Stream a recording and yield one :class:`ObjectSample` per ground-truth object.

    Parameters
    ----------
    chunks : iterable of RecordingChunk
        The recording, in time order (``rec.chunks()`` or a reader's ``chunks()``).
    truth : dict
        Ground truth with ``"sensor"`` and ``"objects"``; each object has
        ``"id"``, ``"label"``, ``"t_in_view_us"`` and ``"track"`` rows
        ``[t_us, x_px, y_px]`` (the centre, at least one row).
    roi_size : int
        Side of the square ROI.
    source : str, optional
        Stored in each sample's ``source``.
    span : {"in_view", "fully_visible"}
        Keep events from the object's whole time in view, or only from the span
        in which its ROI lies wholly on the sensor.
    min_events : int
        Objects with fewer events are dropped.
    finish_lag_us : int
        How long after an object's last time in view the stream must have
        advanced before the object is closed (frames may trail events).

    Yields
    ------
    ObjectSample
        In order of completion. ``t_start_us``/``t_end_us`` are the first and
        last event times (the span's ends when there are no events);
        ``fully_visible_us`` is where the ROI lies wholly on the sensor.
    """
    roi = int(roi_size)
    if roi <= 0:
        raise ConfigError(f"ROI size must be positive, not {roi_size}")
    if span not in _SPANS:
        raise ConfigError(f"span must be one of {', '.join(_SPANS)}, not {span!r}")
    try:
        sensor = tuple(int(v) for v in truth["sensor"])
        objects = list(truth["objects"])
    except (KeyError, TypeError, ValueError):
        raise ConfigError("ground truth needs 'sensor': [width, height] and an 'objects' list") from None
    pending = [o for o in (_prepare(obj, span, roi, sensor) for obj in objects) if o is not None]
    pending.sort(key=lambda o: o.t0)
    nxt = 0
    live: list[_Live] = []
    for chunk in chunks:
        ev = chunk.events
        frames = chunk.frames
        if len(ev):
            t_hi = int(ev.t[-1])
        elif frames is not None and len(frames):
            t_hi = int(frames.t.max())
        else:
            continue
        while nxt < len(pending) and pending[nxt].t0 <= t_hi:
            live.append(pending[nxt])
            nxt += 1
        for obj in live:
            if len(ev):
                _cut_events(obj, ev, roi)
            if frames is not None and len(frames):
                _cut_frames(obj, frames, roi)
        still = []
        for obj in live:
            if t_hi > obj.t1 + finish_lag_us:
                sample = _finish(obj, roi, sensor, source)
                if sample.n_events >= min_events:
                    yield sample
            else:
                still.append(obj)
        live = still
    for obj in live + pending[nxt:]:
        sample = _finish(obj, roi, sensor, source)
        if sample.n_events >= min_events:
            yield sample


def crop_recording(rec, roi_size: int, **kwargs) -> Iterator[ObjectSample]:
    """:func:`crop_objects` over a simulated recording (``rec.chunks()`` and ``rec.truth``)."""
    return crop_objects(rec.chunks(), rec.truth, roi_size, **kwargs)


def _cut_events(obj: _Live, ev: Events, roi: int) -> None:
    i0 = int(np.searchsorted(ev.t, obj.t0, side="left"))
    i1 = int(np.searchsorted(ev.t, obj.t1, side="right"))
    if i1 <= i0:
        return
    t, x, y = ev.t[i0:i1], ev.x[i0:i1], ev.y[i0:i1]
    n = i1 - i0
    idx = np.empty(n, np.int64)
    xr = np.empty(n, XY_DTYPE)
    yr = np.empty(n, XY_DTYPE)
    tr = obj.track
    k = roi_select(
        t,
        x,
        y,
        np.ascontiguousarray(tr[:, 0]),
        np.ascontiguousarray(tr[:, 1]),
        np.ascontiguousarray(tr[:, 2]),
        roi,
        idx,
        xr,
        yr,
    )
    if k:
        sel = idx[:k]
        obj.parts.append((t[sel], xr[:k].copy(), yr[:k].copy(), ev.p[i0:i1][sel]))


def _cut_frames(obj: _Live, frames: Frames, roi: int) -> None:
    exp = frames.exposure_us
    mid = frames.t + (exp // 2 if exp is not None else 0)
    for k in np.flatnonzero((mid >= obj.t0) & (mid <= obj.t1)):
        tr = obj.track
        cx = float(np.interp(mid[k], tr[:, 0], tr[:, 1]))
        cy = float(np.interp(mid[k], tr[:, 0], tr[:, 2]))
        left, top = roi_corner(cx, cy, roi)
        obj.frames_img.append(crop_image(frames.images[k], left, top, roi))
        obj.frames_t.append(int(frames.t[k]))
        if exp is not None:
            obj.frames_exp.append(int(exp[k]))


def _finish(obj: _Live, roi: int, sensor: tuple[int, int], source: str | None) -> ObjectSample:
    if obj.parts:
        cols = [np.concatenate([p[i] for p in obj.parts]) for i in range(4)]
        events = Events(cols[0], cols[1], cols[2], cols[3], roi, roi)
    else:
        events = Events(
            np.empty(0, T_DTYPE), np.empty(0, XY_DTYPE), np.empty(0, XY_DTYPE), np.empty(0, P_DTYPE), roi, roi
        )
    frames = None
    if obj.frames_img:
        exp = np.asarray(obj.frames_exp, T_DTYPE) if len(obj.frames_exp) == len(obj.frames_img) else None
        frames = Frames(np.asarray(obj.frames_t, T_DTYPE), np.stack(obj.frames_img), exp)
    track = track_with_velocity(obj.track)
    t_start = int(events.t[0]) if len(events) else obj.t0
    t_end = int(events.t[-1]) if len(events) else obj.t1
    label = obj.truth.get("label")
    return ObjectSample(
        object_id=int(obj.truth["id"]),
        roi_size=roi,
        events=events,
        t_start_us=t_start,
        t_end_us=t_end,
        track=track,
        fully_visible_us=roi_fully_visible(obj.track, roi, sensor),
        frames=frames,
        label=None if label is None else str(label),
        source=source,
        sensor_size=sensor,
    )
