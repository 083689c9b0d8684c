"""Turning a finished track into an :class:`ObjectSample`.

While a track lives, :class:`ObjectBuilder` keeps the raw events near it and the
frames of its time; when the track ends it smooths the centre (RTS), re-expresses
every event relative to the ROI centred on the object *at that event's time*
(motion compensation), finds the span in which the ROI lies wholly inside the
sensor, crops the frames and samples the track every millisecond.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from evsort.inspection.events import Events, Frames
from evsort.inspection.objects import ObjectSample
from evsort.plugins.tracking import _table
from evsort.plugins.tracking._table import H_CNT, H_OFF, drop_stale_cache
from evsort.plugins.tracking.kalman import CentreFilter

#: Time step of the grid on which the fully-visible span is resolved.
SPAN_RESOLUTION_US = 50
#: Geometry shared with the simulator and the data-set cropper: pixel ``x`` has its centre
#: at coordinate ``x``; the ROI of side ``roi`` centred on ``cx`` starts at column
#: ``ceil(cx - roi/2)`` (``CORNER_EPS`` keeps a centre exactly on a half pixel stable).
CORNER_EPS = 1e-6


def roi_corner(cx, roi: int):
    """Left column (or top row) of the ROI centred on ``cx`` (scalar or array)."""
    return np.ceil(np.asarray(cx) - roi / 2.0 - CORNER_EPS).astype(np.int64)


@numba.njit(cache=True, nogil=True)
def _slopes(tt, c):
    """Rate of change of ``c`` over each interval between track nodes ``tt`` (0 over an empty interval)."""
    m = tt.shape[0]
    s = np.zeros(max(m - 1, 1))
    for j in range(m - 1):
        d = tt[j + 1] - tt[j]
        s[j] = (c[j + 1] - c[j]) / d if d > 0 else 0.0
    return s


@numba.njit(cache=True, nogil=True)
def _roi_pixel(xi, yi, ti, j, tt, cx, cy, sx, sy, roi):
    """Pixel of event ``(xi, yi)`` in the ROI centred on the track at ``ti``: ``(j, u, v)``, ``u = v = -1`` outside.

    The centre is interpolated linearly between the track nodes ``tt`` (held at
    the ends); ``j`` is the node interval to start looking from — events come in
    time order, so it only moves forward — and the one found is returned.
    """
    m = tt.shape[0]
    while j < m - 2 and tt[j + 1] < ti:
        j += 1
    if m == 1 or ti <= tt[0]:
        px = cx[0]
        py = cy[0]
    elif ti >= tt[m - 1]:
        px = cx[m - 1]
        py = cy[m - 1]
    else:
        d = ti - tt[j]
        px = cx[j] + d * sx[j]
        py = cy[j] + d * sy[j]
    half = roi / 2.0
    u = xi - int(math.ceil(px - half - CORNER_EPS))
    v = yi - int(math.ceil(py - half - CORNER_EPS))
    if 0 <= u < roi and 0 <= v < roi:
        return j, u, v
    return j, -1, -1


@numba.njit(cache=True, nogil=True)
def _roi_relative(x, y, t, tt, cx, cy, roi):
    """ROI-relative pixel of each event (column ``x - ceil(cx - roi/2)``), centre interpolated at the event's time; -1 when outside."""
    n = x.shape[0]
    rx = np.empty(n, np.int32)
    ry = np.empty(n, np.int32)
    sx = _slopes(tt, cx)
    sy = _slopes(tt, cy)
    j = 0
    for i in range(n):
        j, rx[i], ry[i] = _roi_pixel(np.int64(x[i]), np.int64(y[i]), t[i], j, tt, cx, cy, sx, sy, roi)
    return rx, ry


@numba.njit(cache=True, nogil=True)
def roi_events_from_log(hist, rows, lt, lx, ly, lp, tt, cx, cy, roi):
    """Events of one track, placed in the ROI centred on the track at each event's time.

    ``rows`` are the track's history rows (time order); each names the segment of
    the event log (``lt, lx, ly, lp``) its packet gave the track, so only the
    track's own events are read, once. Returns ``t, x, y, p`` of the events
    inside the ROI, ``x/y`` relative to it.
    """
    total = 0
    for r in rows:
        total += int(hist[r, H_CNT])
    ot = np.empty(total, np.int64)
    ox = np.empty(total, np.uint16)
    oy = np.empty(total, np.uint16)
    op = np.empty(total, np.int8)
    sx = _slopes(tt, cx)
    sy = _slopes(tt, cy)
    j = 0
    q = 0
    for r in rows:
        a = int(hist[r, H_OFF])
        for i in range(a, a + int(hist[r, H_CNT])):
            j, u, v = _roi_pixel(np.int64(lx[i]), np.int64(ly[i]), lt[i], j, tt, cx, cy, sx, sy, roi)
            if u >= 0:
                ot[q] = lt[i]
                ox[q] = u
                oy[q] = v
                op[q] = lp[i]
                q += 1
    return ot[:q], ox[:q], oy[:q], op[:q]


# roi_events_from_log reads the history layout (H_OFF, H_CNT) of _table.py, frozen into its cached code
drop_stale_cache([roi_events_from_log], [_table.__file__])


def fully_visible_span(tt: np.ndarray, cx: np.ndarray, cy: np.ndarray, roi: int, width: int, height: int):
    """Longest span in which the ROI square centred on the track lies inside the sensor, or None."""
    if tt.size == 0:
        return None
    fine = np.arange(tt[0], tt[-1] + 1, SPAN_RESOLUTION_US, dtype=np.float64)
    x = np.interp(fine, tt, cx)
    y = np.interp(fine, tt, cy)
    left, top = roi_corner(x, roi), roi_corner(y, roi)
    inside = (left >= 0) & (left + roi <= width) & (top >= 0) & (top + roi <= height)
    if not inside.any():
        return None
    # longest run of True
    d = np.diff(np.concatenate([[0], inside.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    k = int(np.argmax(ends - starts))
    return int(round(fine[starts[k]])), int(round(fine[ends[k]]))


def crop_frames(frames: list[tuple[int, np.ndarray]], tt, cx, cy, roi: int) -> Frames | None:
    """Crop each (t, image) to the ROI at that time, padding with zeros outside the sensor."""
    if not frames:
        return None
    out = []
    ts = []
    for t, img in frames:
        if t < tt[0] or t > tt[-1]:
            continue
        x = int(roi_corner(float(np.interp(t, tt, cx)), roi))
        y = int(roi_corner(float(np.interp(t, tt, cy)), roi))
        crop = np.zeros((roi, roi) + img.shape[2:], dtype=img.dtype)
        H, W = img.shape[:2]
        x0, y0 = max(0, x), max(0, y)
        x1, y1 = min(W, x + roi), min(H, y + roi)
        if x1 > x0 and y1 > y0:
            crop[y0 - y : y1 - y, x0 - x : x1 - x] = img[y0:y1, x0:x1]
        out.append(crop)
        ts.append(t)
    if not out:
        return None
    return Frames(np.array(ts, np.int64), np.stack(out))


class ObjectBuilder:
    """Collects what one live track needs to become an object sample."""

    def __init__(self, object_id: int, filt: CentreFilter, roi_size: int, sensor: tuple[int, int]):
        self.object_id = object_id
        self.filter = filt
        self.roi_size = roi_size
        self.sensor = sensor
        self._ev: list[Events] = []
        self._frames: list[tuple[int, np.ndarray]] = []
        self.hits = 1
        self.last_hit_us = filt.t
        self.n_events = 0

    def add_events(self, ev: Events) -> None:
        if len(ev):
            self._ev.append(ev)
            self.n_events += len(ev)

    def add_frame(self, t: int, image: np.ndarray) -> None:
        self._frames.append((int(t), image))

    def build(self, source: str | None = None) -> ObjectSample:
        ts, states = self.filter.smoothed()
        ev = Events.concatenate(self._ev, *self.sensor) if self._ev else Events.empty(*self.sensor)
        return build_sample(self.object_id, self.roi_size, self.sensor, ts, states, ev, self._frames, source)


def dense_track(ts: np.ndarray, states: np.ndarray) -> np.ndarray:
    """Track sampled every ms: rows (t_us, x, y, vx px/ms, vy px/ms)."""
    t0, t1 = int(np.ceil(ts[0])), int(np.floor(ts[-1]))
    grid = np.arange(t0, t1 + 1, 1000, dtype=np.int64)
    if grid.size == 0 or grid[-1] < t1:
        grid = np.append(grid, t1)
    grid = grid.astype(np.float64)
    cols = [grid] + [np.interp(grid, ts, states[:, a, k]) for a, k in ((0, 0), (1, 0), (0, 1), (1, 1))]
    return np.stack(cols, axis=1)


def build_sample(object_id: int, roi_size: int, sensor: tuple[int, int], ts: np.ndarray, states: np.ndarray,
                 ev, frames: list, source: str | None) -> ObjectSample:
    """The object sample of a finished track.

    ``ts``/``states`` are the smoothed centre states (n, 2, ≥2: position, velocity
    per axis); ``ev`` the raw events kept near the track (:class:`Events`), or a
    callable ``(ts, cx, cy) -> (t, x, y, p)`` giving the ROI-relative events;
    ``frames`` (t, image) pairs.
    """
    w, h = sensor
    keep = np.concatenate([[True], np.diff(ts) > 0])
    ts, states = ts[keep], states[keep]
    cx = np.ascontiguousarray(states[:, 0, 0])
    cy = np.ascontiguousarray(states[:, 1, 0])
    if callable(ev):
        rel = Events(*ev(ts, cx, cy), roi_size, roi_size)
    else:
        if len(ev) > 1 and np.any(np.diff(ev.t) < 0):
            ev = ev[np.argsort(ev.t, kind="stable")]
        rx, ry = _roi_relative(ev.x, ev.y, ev.t, ts, cx, cy, roi_size)
        inside = rx >= 0
        rel = Events(ev.t[inside], rx[inside], ry[inside], ev.p[inside], roi_size, roi_size)
    return ObjectSample(
        object_id=object_id,
        roi_size=roi_size,
        events=rel,
        t_start_us=int(rel.t[0]) if len(rel) else int(ts[0]),
        t_end_us=int(rel.t[-1]) if len(rel) else int(ts[-1]),
        track=dense_track(ts, states),
        fully_visible_us=fully_visible_span(ts, cx, cy, roi_size, w, h),
        frames=crop_frames(frames, ts, cx, cy, roi_size),
        source=source,
        sensor_size=(w, h),
    )


def hand_out_events(packet, builders, moves, half: float) -> None:
    """Give each live track the events (and frames) in its ROI during ``packet``.

    ``moves[k]`` is ``(t0, t1, centre0, centre1)``: builder ``k``'s centre moved
    linearly from centre0 at t0 to centre1 at t1 within the packet.
    """
    from evsort.plugins.tracking._density import gather_rois

    ev = packet.events
    if len(ev):
        t0s = np.array([m[0] for m in moves], dtype=np.float64)
        t1s = np.array([m[1] for m in moves], dtype=np.float64)
        c0s = np.array([m[2] for m in moves], dtype=np.float64).reshape(-1, 2)
        c1s = np.array([m[3] for m in moves], dtype=np.float64).reshape(-1, 2)
        ot, ox, oy, op, off = gather_rois(ev.x, ev.y, ev.t, ev.p, t0s, t1s, c0s, c1s, half)
        for k, b in enumerate(builders):
            a, z = off[k], off[k + 1]
            if z > a:
                b.add_events(Events(ot[a:z], ox[a:z], oy[a:z], op[a:z], ev.width, ev.height))
    if packet.frames is not None:
        for b in builders:
            for t_f, img in zip(packet.frames.t, packet.frames.images):
                b.add_frame(int(t_f), img)
