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
from evsort.inspection.numba_cache import drop_stale_cache
from evsort.inspection.objects import ObjectSample

from . import _table
from ._table import CORNER_EPS, H_CNT, H_OFF
from .kalman import CentreFilter

#: Time step of the grid on which the fully-visible span is resolved.
SPAN_RESOLUTION_US = 50


def roi_corner(cx, roi: int):
    """Left column (or top row) of the ROI centred on ``cx`` (scalar or array)."""
    return np.ceil(np.asarray(cx) - roi / 2.0 - CORNER_EPS).astype(np.int64)


@numba.njit(cache=True, nogil=True, inline="always")
def _corner(ti, tj, cj, vj, half):
    """ROI corner (left column or top row) when the centre is ``cj + (ti - tj)·vj``."""
    return np.int64(math.ceil(cj + (ti - tj) * vj - half))


@numba.njit(cache=True, nogil=True, inline="always")
def _has_corner(t, k, t_first, t_last, tj, cxj, cyj, vx, vy, half, left, upper):
    """Whether event ``k`` has the ROI corner ``(left, upper)`` (centre ``c·j + (t - tj)·v``, time clamped)."""
    tk = min(max(float(t[k]), t_first), t_last)
    return _corner(tk, tj, cxj, vx, half) == left and _corner(tk, tj, cyj, vy, half) == upper


@numba.njit(cache=True, nogil=True, inline="always")
def _end_of_corner(t, a, e, t_first, t_last, tj, cxj, cyj, vx, vy, half, left, upper):
    """One past the last event of ``[a, e)`` with event ``a``'s corner ``(left, upper)``.

    Within a node interval each corner coordinate is monotonic in time, so the
    events sharing ``a``'s corner are a prefix of ``[a, e)``: gallop from ``a``,
    then halve.
    """
    if _has_corner(t, e - 1, t_first, t_last, tj, cxj, cyj, vx, vy, half, left, upper):
        return e
    lo = a + 1  # event lo - 1 has the corner
    hi = e - 1  # event hi has not
    step = 1
    while a + step < hi and _has_corner(t, a + step, t_first, t_last, tj, cxj, cyj, vx, vy, half, left, upper):
        lo = a + step + 1
        step *= 2
    if a + step < hi:
        hi = a + step
    while lo < hi:
        mid = (lo + hi) >> 1
        if _has_corner(t, mid, t_first, t_last, tj, cxj, cyj, vx, vy, half, left, upper):
            lo = mid + 1
        else:
            hi = mid
    return lo


@numba.njit(cache=True, nogil=True, inline="always")
def _append_run(t, x, y, p, a, b, left, upper, roi, ot, ou, ov, op, q):
    """Append events ``[a, b)``, all with ROI corner ``(left, upper)``, that lie inside the ROI at ``q``; new ``q``.

    Unsigned indices: numba adds no negative-index wraparound to them. A run that
    lies wholly inside (the usual case: the log holds the events near the track)
    is copied column by column, loops LLVM vectorises; otherwise each event is
    written and kept or overwritten, without a branch.
    """
    n = np.uint64(b - a)
    ua = np.uint64(a)
    uq = np.uint64(q)
    xlo = xhi = x[ua]
    ylo = yhi = y[ua]
    for k in range(np.uint64(1), n):
        xlo = min(xlo, x[ua + k])
        xhi = max(xhi, x[ua + k])
        ylo = min(ylo, y[ua + k])
        yhi = max(yhi, y[ua + k])
    if np.int64(xlo) >= left and np.int64(xhi) - left < roi and np.int64(ylo) >= upper and np.int64(yhi) - upper < roi:
        lx = np.uint16(left)
        ly = np.uint16(upper)
        for k in range(n):
            ot[uq + k] = t[ua + k]
        for k in range(n):
            ou[uq + k] = x[ua + k] - lx
        for k in range(n):
            ov[uq + k] = y[ua + k] - ly
        for k in range(n):
            op[uq + k] = p[ua + k]
        return q + np.int64(n)
    r = np.uint64(roi)
    for k in range(n):
        u = np.int64(x[ua + k]) - left
        v = np.int64(y[ua + k]) - upper
        ot[uq] = t[ua + k]
        ou[uq] = np.uint16(u)
        ov[uq] = np.uint16(v)
        op[uq] = p[ua + k]
        uq += np.uint64((np.uint64(u) < r) & (np.uint64(v) < r))  # negative u, v wrap to large: outside
    return np.int64(uq)


@numba.njit(cache=True, nogil=True)
def place_in_roi(t, x, y, p, starts, counts, tt, cx, cy, roi):
    """The events of the given segments that fall inside the ROI moving with the track, with their ROI pixel.

    The segments (``starts``, ``counts``) of the columns ``t, x, y, p`` are read
    in order and must hold the events in time order. The ROI of side ``roi`` is
    centred on the track (nodes ``tt``, centres ``cx``/``cy``), interpolated
    linearly at each event's time and held at the ends; its left column is
    ``ceil(cx - roi/2)`` (see :data:`CORNER_EPS`). Returns ``t, x, y, p`` of the
    events inside, ``x/y`` relative to the ROI.

    Each event's corner is ``ceil(cx[j] + (t - tt[j])·vx - roi/2 - eps)`` with ``j``
    its node interval and ``vx`` the interval's slope. Between two nodes that is
    a monotonic step function of time, so the events are cut into runs of one
    corner (an object moves a pixel every few hundred µs: a few hundred runs per
    sample), each run's end found by a search, and each run placed by one
    subtraction per column (:func:`_append_run`).
    """
    total = 0
    for s in range(counts.shape[0]):
        total += counts[s]
    ot = np.empty(total, np.int64)
    ou = np.empty(total, np.uint16)
    ov = np.empty(total, np.uint16)
    op = np.empty(total, np.int8)
    q = place_into(t, x, y, p, starts, counts, tt, cx, cy, roi, ot, ou, ov, op, 0)
    return ot[:q], ou[:q], ov[:q], op[:q]


@numba.njit(cache=True, nogil=True)
def place_into(t, x, y, p, starts, counts, tt, cx, cy, roi, ot, ou, ov, op, q):
    """:func:`place_in_roi` writing into ``ot, ou, ov, op`` from index ``q`` (room for every event of the
    segments); returns the new end.

    An event's place depends only on its own time and the track's node interval
    around it, so events placed in several calls, each with the nodes known so
    far covering its events' times, equal one call with all the nodes.
    """
    m = tt.shape[0]
    half = roi / 2.0 + CORNER_EPS
    t_first = tt[0]
    t_last = tt[m - 1]
    j = 0
    for s in range(counts.shape[0]):
        i = starts[s]
        end = starts[s] + counts[s]
        while i < end:
            # the node interval of event i, and the run [i, e) of events within it
            ti = min(max(float(t[i]), t_first), t_last)
            while j < m - 2 and ti > tt[j + 1]:
                j += 1
            tj = tt[j]
            t_next = tt[j + 1] if m > 1 else t_last
            d = t_next - tj
            vx = (cx[j + 1] - cx[j]) / d if d > 0 else 0.0
            vy = (cy[j + 1] - cy[j]) / d if d > 0 else 0.0
            e = end
            if j < m - 2:  # the events with float(t) <= t_next: a prefix of [i, end), found by halving
                lo = i + 1
                while lo < e:
                    mid = (lo + e) >> 1
                    if float(t[mid]) <= t_next:
                        lo = mid + 1
                    else:
                        e = mid
            a = i
            while a < e:
                ta = min(max(float(t[a]), t_first), t_last)
                left = _corner(ta, tj, cx[j], vx, half)
                upper = _corner(ta, tj, cy[j], vy, half)
                b = _end_of_corner(t, a, e, t_first, t_last, tj, cx[j], cy[j], vx, vy, half, left, upper)
                q = _append_run(t, x, y, p, a, b, left, upper, roi, ot, ou, ov, op, q)
                a = b
            i = e
    return q


@numba.njit(cache=True, nogil=True)
def roi_events_from_log(hist, rows, lt, lx, ly, lp, tt, cx, cy, roi):
    """Events of one track, placed in the ROI centred on the track at each event's time.

    ``rows`` are the track's history rows (time order); each names the segment of
    the event log (``lt, lx, ly, lp``) its packet gave the track, so only the
    track's own events are read. Returns ``t, x, y, p`` of the events inside the
    ROI, ``x/y`` relative to it.
    """
    starts = np.empty(rows.shape[0], np.int64)
    counts = np.empty(rows.shape[0], np.int64)
    for k in range(rows.shape[0]):
        starts[k] = int(hist[rows[k], H_OFF])
        counts[k] = int(hist[rows[k], H_CNT])
    return place_in_roi(lt, lx, ly, lp, starts, counts, tt, cx, cy, roi)


# roi_events_from_log reads the history layout (H_OFF, H_CNT) of _table.py, frozen into its cached code
drop_stale_cache([roi_events_from_log], [_table.__file__])


@numba.njit(cache=True, nogil=True, inline="always")
def _slopes(tt, cx, cy, j):
    """The centre's slopes ``(Δcx/Δt, Δcy/Δt)`` over node interval ``j`` (0 for a single node)."""
    if j + 1 >= tt.shape[0]:
        return 0.0, 0.0
    d = tt[j + 1] - tt[j]
    return (cx[j + 1] - cx[j]) / d, (cy[j + 1] - cy[j]) / d


@numba.njit(cache=True, nogil=True, inline="always")
def _interp(f, tt, c, j):
    """``numpy.interp(f, tt, c)`` bit for bit (``tt`` increasing), searching from node ``j``.

    Returns the value and the node interval ``j`` (``tt[j] <= f``), to resume
    from at the next, later ``f``. NumPy's formula: the end values outside
    ``tt``, ``c[j]`` at a node, else ``slope·(f - tt[j]) + c[j]`` with
    ``slope = (c[j+1] - c[j]) / (tt[j+1] - tt[j])``.
    """
    m = tt.shape[0]
    if f < tt[0]:
        return c[0], 0
    if f >= tt[m - 1]:
        return c[m - 1], m - 1
    while j < m - 1 and tt[j + 1] <= f:
        j += 1
    while j > 0 and tt[j] > f:
        j -= 1
    if j >= m - 1 or tt[j] == f:
        return c[j], j
    slope = (c[j + 1] - c[j]) / (tt[j + 1] - tt[j])
    return slope * (f - tt[j]) + c[j], j


@numba.njit(cache=True, nogil=True)
def track_nodes(ts, states):
    """The smoothed track's nodes with strictly increasing time, and the track sampled every ms.

    ``ts``/``states`` as :func:`build_sample` takes them. Returns ``tt, cx, cy``
    (contiguous) and the dense track (rows ``t_us, x, y, vx, vy`` on the
    whole-ms grid from ``ceil(tt[0])``, ending with ``floor(tt[-1])``; the
    columns as :func:`numpy.interp` of the nodes' position and velocity).
    """
    n = ts.shape[0]
    keep = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        if i == 0 or ts[i] - ts[i - 1] > 0:
            keep[m] = i
            m += 1
    tt = np.empty(m)
    cols = np.empty((4, m))
    for r in range(m):
        i = keep[r]
        tt[r] = ts[i]
        cols[0, r] = states[i, 0, 0]
        cols[1, r] = states[i, 1, 0]
        cols[2, r] = states[i, 0, 1]
        cols[3, r] = states[i, 1, 1]
    t0 = math.ceil(tt[0])
    t1 = math.floor(tt[m - 1])
    g = max(0, (t1 - t0) // 1000 + 1)  # np.arange(t0, t1 + 1, 1000)
    extra = 1 if g == 0 or t0 + (g - 1) * 1000 < t1 else 0
    dense = np.empty((g + extra, 5))
    for k in range(g):
        dense[k, 0] = float(t0 + k * 1000)
    if extra:
        dense[g, 0] = float(t1)
    for a in range(4):
        j = 0
        for k in range(g + extra):
            v, j = _interp(dense[k, 0], tt, cols[a], j)
            dense[k, a + 1] = v
    return tt, cols[0].copy(), cols[1].copy(), dense


@numba.njit(cache=True, nogil=True)
def frame_corners(ft, tt, cx, cy, roi):
    """ROI corners (left column, top row) at the frame times ``ft``; -2**62 for a frame outside the track's time.

    The centre as :func:`numpy.interp` gives it, the corner as :func:`roi_corner`.
    """
    out = np.full((ft.shape[0], 2), -(2**62), np.int64)
    for k in range(ft.shape[0]):
        f = float(ft[k])
        if f < tt[0] or f > tt[-1]:
            continue
        x, j = _interp(f, tt, cx, 0)
        y, j = _interp(f, tt, cy, 0)
        out[k, 0] = np.int64(math.ceil(x - roi / 2.0 - CORNER_EPS))
        out[k, 1] = np.int64(math.ceil(y - roi / 2.0 - CORNER_EPS))
    return out


@numba.njit(cache=True, nogil=True)
def _longest_visible_run(tt, cx, cy, roi, width, height, step):
    """First and last index ``k`` of the longest run of grid times ``tt[0] + k·step`` with the ROI inside the sensor.

    The centre is interpolated as :func:`numpy.interp` does (held after the last
    node). Returns ``(-1, -1)`` when the ROI is never inside; of equally long runs
    the first counts.
    """
    n = int(math.ceil((tt[-1] + 1.0 - tt[0]) / step))
    m = tt.shape[0]
    half = roi / 2.0 + CORNER_EPS
    best0 = best1 = -1
    run0 = -1
    j = 0
    sx, sy = _slopes(tt, cx, cy, 0)
    for k in range(n):
        f = tt[0] + k * step
        if j < m - 2 and tt[j + 1] <= f:
            while j < m - 2 and tt[j + 1] <= f:
                j += 1
            sx, sy = _slopes(tt, cx, cy, j)  # once per node interval: the same quotients as per grid time
        if f >= tt[m - 1]:
            x = cx[m - 1]
            y = cy[m - 1]
        else:
            x = sx * (f - tt[j]) + cx[j]
            y = sy * (f - tt[j]) + cy[j]
        left = math.ceil(x - half)
        top = math.ceil(y - half)
        if left >= 0 and left + roi <= width and top >= 0 and top + roi <= height:
            if run0 < 0:
                run0 = k
            if best0 < 0 or k - run0 > best1 - best0:
                best0 = run0
                best1 = k
        else:
            run0 = -1
    return best0, best1


def fully_visible_span(tt: np.ndarray, cx: np.ndarray, cy: np.ndarray, roi: int, width: int, height: int):
    """Longest span in which the ROI square centred on the track lies inside the sensor, or None.

    Resolved on a grid of :data:`SPAN_RESOLUTION_US` from the first node; ``tt``
    must increase strictly.
    """
    if tt.size == 0:
        return None
    k0, k1 = _longest_visible_run(tt, cx, cy, roi, width, height, float(SPAN_RESOLUTION_US))
    if k0 < 0:
        return None
    return int(round(tt[0] + k0 * SPAN_RESOLUTION_US)), int(round(tt[0] + k1 * SPAN_RESOLUTION_US))


def crop_frames(frames: list[tuple[int, np.ndarray]], tt, cx, cy, roi: int) -> Frames | None:
    """Crop each (t, image) to the ROI at that time, padding with zeros outside the sensor."""
    if not frames:
        return None
    ft = np.array([t for t, _ in frames], np.int64)
    corners = frame_corners(ft, tt, cx, cy, roi)
    inside = np.flatnonzero(corners[:, 0] != -(2**62))
    if not inside.size:
        return None
    first = frames[inside[0]][1]
    out = np.zeros((inside.size, roi, roi) + first.shape[2:], dtype=first.dtype)
    for n, k in enumerate(inside.tolist()):
        img = frames[k][1]
        x, y = int(corners[k, 0]), int(corners[k, 1])
        H, W = img.shape[:2]
        x0, y0 = max(0, x), max(0, y)
        x1, y1 = min(W, x + roi), min(H, y + roi)
        if x1 > x0 and y1 > y0:
            out[n, y0 - y : y1 - y, x0 - x : x1 - x] = img[y0:y1, x0:x1]
    return Frames(ft[inside], out)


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


def build_sample(
    object_id: int,
    roi_size: int,
    sensor: tuple[int, int],
    ts: np.ndarray,
    states: np.ndarray,
    ev,
    frames: list,
    source: str | None,
) -> ObjectSample:
    """The object sample of a finished track.

    ``ts``/``states`` are the smoothed centre states (n, 2, ≥2: position, velocity
    per axis); ``ev`` the raw events kept near the track (:class:`Events`), or a
    callable ``(ts, cx, cy) -> (t, x, y, p)`` giving the ROI-relative events;
    ``frames`` (t, image) pairs.
    """
    w, h = sensor
    ts, cx, cy, track = track_nodes(np.ascontiguousarray(ts, np.float64), np.ascontiguousarray(states, np.float64))
    if callable(ev):
        rel = Events(*ev(ts, cx, cy), roi_size, roi_size)
    else:
        if len(ev) > 1 and np.any(np.diff(ev.t) < 0):
            ev = ev[np.argsort(ev.t, kind="stable")]
        whole = (np.zeros(1, np.int64), np.array([len(ev)], np.int64))
        rel = Events(*place_in_roi(ev.t, ev.x, ev.y, ev.p, *whole, ts, cx, cy, roi_size), roi_size, roi_size)
    return ObjectSample(
        object_id=object_id,
        roi_size=roi_size,
        events=rel,
        t_start_us=int(rel.t[0]) if len(rel) else int(ts[0]),
        t_end_us=int(rel.t[-1]) if len(rel) else int(ts[-1]),
        track=track,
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
