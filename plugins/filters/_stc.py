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
One flat int32 array ``ts``: ``planes × (H + 2r) × (W + 2r)`` map cells, each holding
its pixel's own newest time relative to a base (µs) — ``planes`` is 2 with
``same_polarity`` (plane 1 for ON) else 1 — then :data:`TAIL` cells no pixel owns
(the vector row reads of :func:`count_recent` pass the last cell). int32 halves
the cache footprint against int64 (measured ~10 % faster); the base moves forward
before relative times pass :data:`REBASE_AT`. Hot pixels' cells hold :data:`HOT`
forever: the event test reads the own cell anyway, and ``HOT`` is too old to
support anyone.

The test counts the neighbours holding a time ``>= t - dt`` with one vector read
per row (:mod:`._simd`) and writes one cell. For ``k = 1`` that beats jAER's
write-to-neighbours map (seed 004 §15.4.1; every event writes its time into its 8
neighbours' cells and the test reads one), which the scalar code here used: 3.6
against 4.5 ns per event at radius 1, and at radius 2 the map would take 24 stores.

The scalars travel in one small int64 array ``prm`` (indices ``P_*``): a numba
call costs ~0.07 µs per argument, and eight scalar arguments cost ~0.5 µs per
packet — a tenth of what the whole test takes for a 2 400-event packet. ``prm``
also carries the base, which the kernels move themselves (:func:`prepare`).
Radius and polarity planes are compile-time constants: one exported kernel per
radius (1–3) and map layout, so no kernel carries arithmetic it does not need.

``decide_*`` kernels write one ``uint8`` decision per event; ``filter_*`` kernels
write the kept events into the output buffer ``out`` (four columns, see
:func:`._compact.columns`) from slot ``prm[P_OUT]`` on, four events at a time, and
return their number. Both return ``-1`` when one packet spans more than
:data:`REBASE_AT` µs (the caller raises).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import types
from numba.extending import overload

from evsort.inspection.numba_cache import cached_kernels, drop_stale_cache

from . import _compact, _simd
from ._compact import U0, U1, U2, U3, U4, columns, store1, store4
from ._simd import count_recent

#: A cell no event has written (far older than any window).
NEVER = np.int32(-(2**31) + 1)
#: A hot pixel's cell: never supports, its events are dropped.
HOT = np.int32(-(2**31) + 2)
#: Move the base forward once relative times pass this (µs, ~17.9 min).
REBASE_AT = 2**30
#: Cells after the map planes: the vector row reads of the last row pass its end by up to 3.
TAIL = 8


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
P_OUT = 10  #: first output slot for ``filter_*``
N_PARAMS = 11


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


# --- the kernels ------------------------------------------------------------------------------
#
# ``radius`` and ``two_planes`` are constants in every caller: the exported kernels
# below pass them to drivers numba inlines into them. No array is read inside a
# conditional: numba would then keep reference counting inside the loop.


def _plane_offset(prm, p, i, two_planes):
    """Offset of event ``i``'s plane: 0 with one map, else ``prm[P_PLANE]`` for ON events (a load, never a branch)."""
    return np.uint64(prm[P_ZERO + np.int64((p[i] > 0) & two_planes)])


@overload(_plane_offset, prefer_literal=True)
def _plane_offset_impl(prm, p, i, two_planes):
    if isinstance(two_planes, types.BooleanLiteral) and not two_planes.literal_value:
        return lambda prm, p, i, two_planes: U0  # one map: nothing to load, ~0.7 ns per event less
    return _plane_offset


@numba.njit(nogil=True)
def _supported(t, x, y, ts, rule, i, plane_offset, radius):
    """Decision (0/1) for event ``i``; updates the map.

    ``rule`` is ``(S, base, dt32, k)``: the map's row stride, the packet's time base, the support window as int32
    and the number of supporting neighbours needed, as the drivers below build it from ``prm``.
    """
    S, base, dt32, k = rule
    R = np.uint64(radius)
    c = (np.uint64(y[i]) + R) * S + np.uint64(x[i]) + R + plane_offset
    own = ts[c]
    tr = np.int32(t[i] - base)
    cnt = count_recent(ts, c, S, tr - dt32, radius)
    hot = own == HOT
    ts[c] = own if hot else tr  # a hot pixel leaves no trace
    return np.uint64((cnt >= k) & (not hot))


@numba.njit(nogil=True, inline="always")
def _decide(t, x, y, p, ts, prm, keep, radius, two_planes):
    base = prepare(t, ts, prm)
    if base < 0:
        return np.int64(-1)
    rule = (np.uint64(prm[P_STRIDE]), base, np.int32(prm[P_DT]), prm[P_K])
    for i in range(t.shape[0]):
        ui = np.uint64(i)
        keep[i] = np.uint8(_supported(t, x, y, ts, rule, ui, _plane_offset(prm, p, ui, two_planes), radius))
    return np.int64(0)


@numba.njit(nogil=True, inline="always")
def _filter(t, x, y, p, ts, prm, out, radius, two_planes):
    src = (t, x, y, p)
    dst = columns(out)
    base = prepare(t, ts, prm)
    if base < 0:
        return np.int64(-1)
    rule = (np.uint64(prm[P_STRIDE]), base, np.int32(prm[P_DT]), prm[P_K])
    at = prm[P_OUT]
    n = np.uint64(t.shape[0])
    j = np.uint64(at)
    i = U0
    while i + U4 <= n:
        j1 = j + _supported(t, x, y, ts, rule, i, _plane_offset(prm, p, i, two_planes), radius)
        j2 = j1 + _supported(t, x, y, ts, rule, i + U1, _plane_offset(prm, p, i + U1, two_planes), radius)
        j3 = j2 + _supported(t, x, y, ts, rule, i + U2, _plane_offset(prm, p, i + U2, two_planes), radius)
        j4 = j3 + _supported(t, x, y, ts, rule, i + U3, _plane_offset(prm, p, i + U3, two_planes), radius)
        store4(src, i, dst, j, j1, j2, j3)
        j = j4
        i += U4
    while i < n:
        kept = _supported(t, x, y, ts, rule, i, _plane_offset(prm, p, i, two_planes), radius)
        store1(src, i, dst, j)
        j += kept
        i += U1
    return np.int64(j) - at


# One (decide, filter) pair per radius and map layout; ``*_pol``: one map per polarity.
# (numba cannot cache kernels made by a factory, hence written out.)

@numba.njit(cache=True, nogil=True)
def decide_r1(t, x, y, p, ts, prm, keep):
    """Radius 1, one map: one decision per event into ``keep``; returns 0 (or -1, see :func:`prepare`)."""
    return _decide(t, x, y, p, ts, prm, keep, 1, False)


@numba.njit(cache=True, nogil=True)
def filter_r1(t, x, y, p, ts, prm, out):
    """Radius 1, one map: write the kept events to ``out`` from slot ``prm[P_OUT]`` on; returns their number (or -1)."""
    return _filter(t, x, y, p, ts, prm, out, 1, False)


@numba.njit(cache=True, nogil=True)
def decide_r1_pol(t, x, y, p, ts, prm, keep):
    return _decide(t, x, y, p, ts, prm, keep, 1, True)


@numba.njit(cache=True, nogil=True)
def filter_r1_pol(t, x, y, p, ts, prm, out):
    return _filter(t, x, y, p, ts, prm, out, 1, True)


@numba.njit(cache=True, nogil=True)
def decide_r2(t, x, y, p, ts, prm, keep):
    return _decide(t, x, y, p, ts, prm, keep, 2, False)


@numba.njit(cache=True, nogil=True)
def filter_r2(t, x, y, p, ts, prm, out):
    return _filter(t, x, y, p, ts, prm, out, 2, False)


@numba.njit(cache=True, nogil=True)
def decide_r2_pol(t, x, y, p, ts, prm, keep):
    return _decide(t, x, y, p, ts, prm, keep, 2, True)


@numba.njit(cache=True, nogil=True)
def filter_r2_pol(t, x, y, p, ts, prm, out):
    return _filter(t, x, y, p, ts, prm, out, 2, True)


@numba.njit(cache=True, nogil=True)
def decide_r3(t, x, y, p, ts, prm, keep):
    return _decide(t, x, y, p, ts, prm, keep, 3, False)


@numba.njit(cache=True, nogil=True)
def filter_r3(t, x, y, p, ts, prm, out):
    return _filter(t, x, y, p, ts, prm, out, 3, False)


@numba.njit(cache=True, nogil=True)
def decide_r3_pol(t, x, y, p, ts, prm, keep):
    return _decide(t, x, y, p, ts, prm, keep, 3, True)


@numba.njit(cache=True, nogil=True)
def filter_r3_pol(t, x, y, p, ts, prm, out):
    return _filter(t, x, y, p, ts, prm, out, 3, True)


#: (filter, decide) kernels by (radius, same_polarity).
KERNELS = {
    (1, False): (filter_r1, decide_r1),
    (1, True): (filter_r1_pol, decide_r1_pol),
    (2, False): (filter_r2, decide_r2),
    (2, True): (filter_r2_pol, decide_r2_pol),
    (3, False): (filter_r3, decide_r3),
    (3, True): (filter_r3_pol, decide_r3_pol),
}


# the kernels here embed the helpers of these files (see drop_stale_cache)
drop_stale_cache(cached_kernels(globals()), [_compact.__file__, _simd.__file__])
