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
One flat int32 array ``ts``: ``planes × (H + 2r) × (W + 2r)`` map cells holding
times relative to a base (µs) — ``planes`` is 2 with ``same_polarity`` (plane 1 for
ON) else 1 — then :data:`TAIL` cells no pixel owns (the 4-cell row reads of
:func:`count_recent_3x3` pass the last cell by one). int32 halves the cache
footprint against int64 (measured ~10 % faster); the base moves forward before
relative times pass :data:`REBASE_AT`.

The scalars travel in one small int64 array ``prm`` (indices ``P_*``): a numba
call costs ~0.07 µs per argument, and eight scalar arguments cost ~0.5 µs per
packet — a tenth of what the whole test takes for a 2 400-event packet. ``prm``
also carries the base, which the kernels move themselves (:func:`prepare`).

* Radius 1 (the paper's filter, any ``k``): each cell holds its pixel's own newest
  time, and the test counts the 8 neighbours holding a time ``>= t - dt`` with three
  4-cell vector reads (:mod:`._simd`) and writes one cell. Hot pixels' cells hold
  :data:`HOT` forever: the event test reads the own cell anyway, and ``HOT`` is too
  old to support anyone. For ``k = 1`` this beats jAER's write-to-neighbours map
  (8 scattered stores per event): 3.6 against 4.5 ns per event here.
* Radius >= 2, ``k >= 2``: the same own-time map, the ``(2r + 1)² − 1`` neighbours
  read one by one.
* Radius >= 2, ``k = 1``: jAER's fast form (seed 004 §15.4.1): each event writes its
  time into its neighbours' cells, so a cell holds the newest time of any neighbour
  and the test reads one cell. Writes to the padding border need no bounds checks.
  Hot pixels are looked up in a separate uint8 array ``hot`` of one plane's layout
  (neighbours overwrite map cells, so the map cannot mark them).

``decide_*`` kernels write one ``uint8`` decision per event; ``filter_*`` kernels
write the kept events into the output buffer ``out`` (four columns, see
:func:`._compact.columns`) from slot ``prm[P_OUT]`` on and return their number. Both return ``-1`` when one packet
spans more than :data:`REBASE_AT` µs (the caller raises).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import types
from numba.extending import overload

from evsort.plugins.filters._compact import U0, U1, U2, U3, U4, columns, compact, store1, store4
from evsort.plugins.filters._simd import count_recent_3x3

#: A cell no event has written (far older than any window).
NEVER = np.int32(-(2**31) + 1)
#: A hot pixel's cell in the own-time map (k >= 2): never supports, its events are dropped.
HOT = np.int32(-(2**31) + 2)
#: Move the base forward once relative times pass this (µs, ~17.9 min).
REBASE_AT = 2**30
#: Cells after the map planes: the 4-cell row reads of the last row pass its end by one.
TAIL = 4


# indices into the parameter array ``prm``
P_ZERO = 0  #: always 0: ``prm[P_ZERO + on]`` is the offset of an event's plane (a load, never a branch)
P_PLANE = 1  #: cells per plane
P_STRIDE = 2  #: cells per map row, W + 2r
P_MAP = 3  #: map cells (planes × plane); :data:`TAIL` cells follow
P_BASE = 4  #: time origin of the map, µs
P_HAS_BASE = 5  #: 0 until the first event sets the base
P_DT = 6  #: support window, µs (inclusive)
P_RADIUS = 7
P_K = 8
P_SAME_POLARITY = 9
P_HOT = 10  #: neighbour map (k = 1, radius >= 2): 1 when ``hot`` flags any pixel
P_OUT = 11  #: first output slot for ``filter_*``
N_PARAMS = 12


@numba.njit(cache=True, nogil=True)
def shift_map(ts, cells, delta):
    """Move the time origin of ``ts[:cells]`` forward by ``delta`` µs (old times sink, clamped at NEVER)."""
    floor = np.int64(NEVER)
    for i in range(cells):
        v = ts[i]
        if v == HOT or v == NEVER:
            continue
        nv = np.int64(v) - delta
        ts[i] = np.int32(nv if nv > floor else floor)


@numba.njit(cache=True, nogil=True)
def clear_map(ts, cells):
    """Forget every time in ``ts[:cells]``; hot pixels stay hot."""
    for i in range(cells):
        if ts[i] != HOT:
            ts[i] = NEVER


@numba.njit(cache=True, nogil=True)
def prepare(t, ts, prm):
    """Fix the base for a packet with times ``t`` (non-empty); returns the base, or -1 when the packet is too long.

    The first packet sets the base. A packet starting before the base is a new
    stream fed without reset: the map starts clean (hot pixels stay). A packet
    ending :data:`REBASE_AT` µs or more after the base moves it to the packet's start.
    """
    first = t[0]
    last = t[t.shape[0] - 1]
    cells = prm[P_MAP]
    if prm[P_HAS_BASE] == 0:
        prm[P_BASE] = first
        prm[P_HAS_BASE] = 1
    if first < prm[P_BASE]:
        clear_map(ts, cells)
        prm[P_BASE] = first
    if last - prm[P_BASE] >= REBASE_AT:
        if last - first >= REBASE_AT:
            return np.int64(-1)
        shift_map(ts, cells, first - prm[P_BASE])
        prm[P_BASE] = first
    return prm[P_BASE]


# --- radius 1, any k: the paper's filter ----------------------------------------------------
#
# ``two_planes`` is a constant in every caller: the exported kernels below pass True or
# False to a driver numba inlines into them, so each is compiled without the polarity
# arithmetic it does not need (~0.7 ns per event). No array is read inside a
# conditional: numba would then keep reference counting inside the loop.


def _plane_offset(prm, p, i, two_planes):
    """Offset of event ``i``'s plane: 0 with one map, else ``prm[P_PLANE]`` for ON events (a load, never a branch)."""
    return np.uint64(prm[P_ZERO + np.int64((p[i] > 0) & two_planes)])


@overload(_plane_offset, prefer_literal=True)
def _plane_offset_impl(prm, p, i, two_planes):
    if isinstance(two_planes, types.BooleanLiteral) and not two_planes.literal_value:
        return lambda prm, p, i, two_planes: U0  # one map: nothing to load, one register less
    return _plane_offset


@numba.njit(nogil=True)
def _count_r1(t, x, y, ts, S, base, dt32, k, i, plane_offset):
    """Decision (0/1) for event ``i`` with the 3×3 own-time map; updates the map."""
    c = (np.uint64(y[i]) + U1) * S + np.uint64(x[i]) + U1 + plane_offset
    own = ts[c]
    tr = np.int32(t[i] - base)
    cnt = count_recent_3x3(ts, c, S, tr - dt32)
    hot = own == HOT
    ts[c] = own if hot else tr  # a hot pixel leaves no trace
    return np.uint64((cnt >= k) & (not hot))


@numba.njit(nogil=True, inline="always")
def _decide_r1(t, x, y, p, ts, prm, keep, two_planes):
    base = prepare(t, ts, prm)
    if base < 0:
        return np.int64(-1)
    S = np.uint64(prm[P_STRIDE])
    dt32 = np.int32(prm[P_DT])
    k = prm[P_K]
    for i in range(t.shape[0]):
        keep[i] = np.uint8(_count_r1(t, x, y, ts, S, base, dt32, k, np.uint64(i), _plane_offset(prm, p, np.uint64(i), two_planes)))
    return np.int64(0)


@numba.njit(nogil=True, inline="always")
def _filter_r1(t, x, y, p, ts, prm, out, two_planes):
    out_t, out_x, out_y, out_p = columns(out)
    base = prepare(t, ts, prm)
    if base < 0:
        return np.int64(-1)
    S = np.uint64(prm[P_STRIDE])
    dt32 = np.int32(prm[P_DT])
    k = prm[P_K]
    at = prm[P_OUT]
    n = np.uint64(t.shape[0])
    j = np.uint64(at)
    i = U0
    while i + U4 <= n:
        j1 = j + _count_r1(t, x, y, ts, S, base, dt32, k, i, _plane_offset(prm, p, i, two_planes))
        j2 = j1 + _count_r1(t, x, y, ts, S, base, dt32, k, i + U1, _plane_offset(prm, p, i + U1, two_planes))
        j3 = j2 + _count_r1(t, x, y, ts, S, base, dt32, k, i + U2, _plane_offset(prm, p, i + U2, two_planes))
        j4 = j3 + _count_r1(t, x, y, ts, S, base, dt32, k, i + U3, _plane_offset(prm, p, i + U3, two_planes))
        store4(t, x, y, p, i, out_t, out_x, out_y, out_p, j, j1, j2, j3)
        j = j4
        i += U4
    while i < n:
        kept = _count_r1(t, x, y, ts, S, base, dt32, k, i, _plane_offset(prm, p, i, two_planes))
        store1(t, x, y, p, i, out_t, out_x, out_y, out_p, j)
        j += kept
        i += U1
    return np.int64(j) - at


@numba.njit(cache=True, nogil=True)
def decide_count_r1(t, x, y, p, ts, prm, keep):
    """Radius 1, one map: one decision per event into ``keep``; returns 0 (or -1, see :func:`prepare`)."""
    return _decide_r1(t, x, y, p, ts, prm, keep, False)


@numba.njit(cache=True, nogil=True)
def decide_count_r1_pol(t, x, y, p, ts, prm, keep):
    """:func:`decide_count_r1` with one map per polarity (``same_polarity``)."""
    return _decide_r1(t, x, y, p, ts, prm, keep, True)


@numba.njit(cache=True, nogil=True)
def filter_count_r1(t, x, y, p, ts, prm, out):
    """Radius 1, one map: write the kept events to ``out`` from slot ``prm[P_OUT]`` on; returns their number (or -1)."""
    return _filter_r1(t, x, y, p, ts, prm, out, False)


@numba.njit(cache=True, nogil=True)
def filter_count_r1_pol(t, x, y, p, ts, prm, out):
    """:func:`filter_count_r1` with one map per polarity (``same_polarity``)."""
    return _filter_r1(t, x, y, p, ts, prm, out, True)


# --- radius >= 2 (radius 1 has the kernels above) ----------------------------------------------
#
# These keep the whole event in the loop body: a helper with loops or early returns
# inlined into a caller makes numba keep reference-count calls inside the loop.


@numba.njit(cache=True, nogil=True)
def decide_count(t, x, y, p, ts, prm, keep):
    """k >= 2, any radius (radius 1 has :func:`decide_count_r1`): one decision per event into ``keep``; returns 0 (or -1)."""
    base = prepare(t, ts, prm)
    if base < 0:
        return np.int64(-1)
    S = np.uint64(prm[P_STRIDE])
    R = np.uint64(prm[P_RADIUS])
    pl = np.uint64(prm[P_PLANE])
    dt32 = np.int32(prm[P_DT])
    k = prm[P_K]
    same_pol = prm[P_SAME_POLARITY] != 0
    side = 2 * prm[P_RADIUS] + 1
    for i in range(t.shape[0]):
        c = (np.uint64(y[i]) + R) * S + np.uint64(x[i]) + R
        if same_pol and p[i] > 0:
            c += pl
        own = ts[c]
        if own == HOT:
            keep[i] = 0
            continue
        tr = np.int32(t[i] - base)
        lim = tr - dt32
        cnt = np.int64(0)
        top = c - R * S - R
        for dv in range(side):
            r0 = top + np.uint64(dv) * S
            for du in range(side):
                cnt += np.int64(ts[r0 + np.uint64(du)] >= lim)
        cnt -= np.int64(own >= lim)
        ts[c] = tr
        keep[i] = 1 if cnt >= k else 0
    return np.int64(0)


@numba.njit(cache=True, nogil=True)
def filter_count(t, x, y, p, ts, prm, out):
    """k >= 2, any radius: write the kept events to ``out`` from slot ``prm[P_OUT]`` on; returns their number (or -1)."""
    keep = np.empty(t.shape[0], np.uint8)
    if decide_count(t, x, y, p, ts, prm, keep) < 0:
        return np.int64(-1)
    return compact(t, x, y, p, keep, out, prm[P_OUT])


@numba.njit(cache=True, nogil=True)
def decide_k1(t, x, y, p, ts, hot, prm, keep):
    """k = 1 with the write-to-neighbours map, any radius: one decision per event into ``keep``; returns 0 (or -1)."""
    base = prepare(t, ts, prm)
    if base < 0:
        return np.int64(-1)
    S = np.uint64(prm[P_STRIDE])
    R = np.uint64(prm[P_RADIUS])
    pl = np.uint64(prm[P_PLANE])
    dt32 = np.int32(prm[P_DT])
    same_pol = prm[P_SAME_POLARITY] != 0
    side = 2 * prm[P_RADIUS] + 1
    has_hot = prm[P_HOT] != 0
    for i in range(t.shape[0]):
        c = (np.uint64(y[i]) + R) * S + np.uint64(x[i]) + R
        if has_hot and hot[c] != 0:
            keep[i] = 0
            continue
        if same_pol and p[i] > 0:
            c += pl
        tr = np.int32(t[i] - base)
        own = ts[c]
        keep[i] = 1 if own >= tr - dt32 else 0
        # write own time into every neighbour; the own cell keeps its value, so a
        # pixel's own events never support it
        top = c - R * S - R
        for dv in range(side):
            r0 = top + np.uint64(dv) * S
            for du in range(side):
                ts[r0 + np.uint64(du)] = tr
        ts[c] = own
    return np.int64(0)


@numba.njit(cache=True, nogil=True)
def filter_k1(t, x, y, p, ts, hot, prm, out):
    """k = 1 with the write-to-neighbours map, any radius: write the kept events to ``out`` from slot ``prm[P_OUT]`` on; returns their number (or -1)."""
    keep = np.empty(t.shape[0], np.uint8)
    if decide_k1(t, x, y, p, ts, hot, prm, keep) < 0:
        return np.int64(-1)
    return compact(t, x, y, p, keep, out, prm[P_OUT])
