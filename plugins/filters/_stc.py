"""Numba kernels of the spatio-temporal correlation (background-activity) filter.

The rule (the same for every kernel here)
-----------------------------------------
An event ``(x, y, p, t)`` is *supported* by a neighbouring pixel ``(u, v)`` when
``max(|u - x|, |v - y|) <= radius``, ``(u, v) != (x, y)`` and the newest earlier
event at ``(u, v)`` (of the same polarity when ``same_polarity``) has a time
``t_s`` with ``t - t_s <= dt``. The event is kept when at least ``k`` *distinct*
neighbouring pixels support it. So:

* the pixel's own earlier events never count (a hot or flickering pixel cannot
  support itself — jAER's BackgroundActivityFilter does the same);
* two events of one neighbouring pixel count once (they are one supporter);
* the window is inclusive: a supporter exactly ``dt`` µs old still counts
  (jAER's rule; dv-processing's filter uses ``t - t_s < dt``);
* every event — kept or not — updates the state, so a noise event can support a
  later one (the classic filter behaves this way);
* events at the sensor's borders simply have fewer neighbours: the state maps
  carry a border of ``radius`` cells that never holds a real time.

Hot pixels can be dropped in the same pass: their events are removed *before* the
correlation test and leave no trace in the state — what a hot-pixel stage placed
in front of the filter does.

State
-----
One flat int32 map of ``planes × (H + 2r) × (W + 2r)`` cells holding times
relative to ``base`` (µs); ``planes`` is 2 with ``same_polarity`` (plane 1 for ON)
else 1. int32 halves the map's cache footprint against int64 (measured ~10 %
faster); the caller moves ``base`` forward before times drift past 2³⁰ µs.

* ``k == 1`` uses jAER's fast form (seed 004 §15.4.1): each event writes its time
  into its neighbours' cells, so a cell holds the newest time of any neighbour and
  the test reads one cell. Writes to the padding border need no bounds checks.
  Hot pixels are looked up in a separate mask (neighbours overwrite their cells).
* ``k >= 2`` needs the number of distinct supporters, so each cell holds the
  pixel's own newest time and the test reads the ``(2r + 1)² − 1`` neighbours.
  Hot pixels' cells hold :data:`HOT` forever: the event test reads the own cell
  anyway, and ``HOT`` is too old to support anyone.

Each ``decide_*`` kernel writes one ``uint8`` decision per event into ``keep``; the
``filter_*`` kernels also copy the kept events into output columns and return
their number (one call per packet keeps the Python overhead per packet small).
"""

from __future__ import annotations

import numba
import numpy as np

from evsort.plugins.filters._compact import compact

#: A cell no event has written (far older than any window).
NEVER = np.int32(-(2**31) + 1)
#: A hot pixel's cell in the own-time map (k >= 2): never supports, its events are dropped.
HOT = np.int32(-(2**31) + 2)
#: Move ``base`` forward once relative times pass this (µs, ~17.9 min).
REBASE_AT = 2**30


# Index arithmetic is unsigned on purpose: numba adds a negative-index wrap-around
# check to every access through a signed index, which costs ~40 % here. (Mixing
# uint64 with int64 would make floats, so every index term is uint64.)
_U1 = np.uint64(1)


@numba.njit(cache=True, nogil=True)
def decide_k1(t, x, y, p, ts, stride, plane, base, dt, radius, same_polarity, hot, width, keep):
    """k = 1 with jAER's write-to-neighbours map.

    Parameters
    ----------
    t, x, y, p : ndarray
        Event columns (int64, uint16, uint16, int8).
    ts : ndarray, int32, flat
        State map, ``stride = W + 2r`` cells per row, ``plane`` cells per plane.
    base : int
        Time origin of the map (µs); ``t - base`` must stay below 2³¹ − dt.
    dt : int
        Support window in µs (inclusive).
    radius : int
        Neighbourhood radius in pixels.
    same_polarity : bool
        Only supporters of the event's polarity count.
    hot : ndarray, uint8, flat (W*H) or empty
        Hot pixels (non-zero) to drop before the test.
    width : int
        Sensor width (row length of ``hot``).
    keep : ndarray, uint8
        Receives one decision per event.
    """
    n = t.shape[0]
    has_hot = hot.shape[0] > 0
    dt32 = np.int32(dt)
    S = np.uint64(stride)
    R = np.uint64(radius)
    W = np.uint64(width)
    PL = np.uint64(plane)
    side = 2 * radius + 1
    for i in range(n):
        xi = np.uint64(x[i])
        yi = np.uint64(y[i])
        if has_hot and hot[yi * W + xi] != 0:
            keep[i] = 0
            continue
        tr = np.int32(t[i] - base)
        c = (yi + R) * S + xi + R
        if same_polarity and p[i] > 0:
            c += PL
        own = ts[c]
        keep[i] = 1 if own >= tr - dt32 else 0
        # write own time into every neighbour; the own cell keeps its value, so a
        # pixel's own events never support it
        if radius == 1:
            a = c - S
            b = c + S
            ts[a - _U1] = tr
            ts[a] = tr
            ts[a + _U1] = tr
            ts[c - _U1] = tr
            ts[c + _U1] = tr
            ts[b - _U1] = tr
            ts[b] = tr
            ts[b + _U1] = tr
        else:
            top = c - R * S - R
            for dv in range(side):
                r0 = top + np.uint64(dv) * S
                for du in range(side):
                    ts[r0 + np.uint64(du)] = tr
            ts[c] = own


@numba.njit(cache=True, nogil=True)
def decide_count(t, x, y, p, ts, stride, plane, base, dt, radius, k, same_polarity, keep):
    """k >= 2: count distinct supporting neighbours in the own-time map.

    Parameters as :func:`decide_k1`, plus ``k``, the number of distinct
    neighbouring pixels that must support an event. Hot pixels are :data:`HOT`
    cells of ``ts`` (in every plane).
    """
    n = t.shape[0]
    dt32 = np.int32(dt)
    S = np.uint64(stride)
    R = np.uint64(radius)
    PL = np.uint64(plane)
    side = 2 * radius + 1
    for i in range(n):
        xi = np.uint64(x[i])
        yi = np.uint64(y[i])
        c = (yi + R) * S + xi + R
        if same_polarity and p[i] > 0:
            c += PL
        if ts[c] == HOT:
            keep[i] = 0
            continue
        tr = np.int32(t[i] - base)
        lim = tr - dt32
        if radius == 1:
            # unrolled 3x3, branch-free sum of comparisons
            a = c - S
            b = c + S
            cnt = (
                np.int32(ts[a - _U1] >= lim)
                + np.int32(ts[a] >= lim)
                + np.int32(ts[a + _U1] >= lim)
                + np.int32(ts[c - _U1] >= lim)
                + np.int32(ts[c + _U1] >= lim)
                + np.int32(ts[b - _U1] >= lim)
                + np.int32(ts[b] >= lim)
                + np.int32(ts[b + _U1] >= lim)
            )
        else:
            cnt = np.int32(0)
            top = c - R * S - R
            for dv in range(side):
                r0 = top + np.uint64(dv) * S
                for du in range(side):
                    cnt += np.int32(ts[r0 + np.uint64(du)] >= lim)
            cnt -= np.int32(ts[c] >= lim)
        ts[c] = tr
        keep[i] = 1 if cnt >= k else 0


@numba.njit(cache=True, nogil=True)
def filter_k1(t, x, y, p, ts, stride, plane, base, dt, radius, same_polarity, hot, width, keep,
              out_t, out_x, out_y, out_p):
    """:func:`decide_k1` then compaction into ``out_*`` in one call; returns the number kept."""
    decide_k1(t, x, y, p, ts, stride, plane, base, dt, radius, same_polarity, hot, width, keep)
    return compact(t, x, y, p, keep, out_t, out_x, out_y, out_p)


@numba.njit(cache=True, nogil=True)
def filter_count(t, x, y, p, ts, stride, plane, base, dt, radius, k, same_polarity, keep,
                 out_t, out_x, out_y, out_p):
    """:func:`decide_count` then compaction into ``out_*`` in one call; returns the number kept."""
    decide_count(t, x, y, p, ts, stride, plane, base, dt, radius, k, same_polarity, keep)
    return compact(t, x, y, p, keep, out_t, out_x, out_y, out_p)


@numba.njit(cache=True, nogil=True)
def shift_map(ts, delta):
    """Move the map's time origin forward by ``delta`` µs (old times sink, clamped at NEVER)."""
    floor = np.int64(NEVER)
    for i in range(ts.shape[0]):
        v = ts[i]
        if v == HOT or v == NEVER:
            continue
        nv = np.int64(v) - delta
        ts[i] = np.int32(nv if nv > floor else floor)
