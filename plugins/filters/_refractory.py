"""Numba kernels of the per-pixel refractory-period filter."""

from __future__ import annotations

import numba
import numpy as np

from evsort.inspection.numba_cache import cached_kernels, drop_stale_cache

from . import _compact
from ._compact import U0, U1, U2, U3, U4, columns, store1, store4

#: Initial "last event" time of every pixel: long ago, ``t - NEVER`` cannot overflow.
NEVER = np.int64(-(2**62))


@numba.njit(nogil=True)
def _passes(t, x, y, last, w, period, restart_on_dropped, i):
    """Decision (0/1) for event ``i``; updates its pixel's reference time (no branch)."""
    c = np.uint64(y[i]) * w + np.uint64(x[i])
    ti = t[i]
    prev = last[c]
    ok = ti - prev >= period
    last[c] = ti if (ok or restart_on_dropped) else prev
    return U1 if ok else U0


@numba.njit(cache=True, nogil=True)
def decide_refractory(t, x, y, last, width, period, restart_on_dropped, keep):
    """Drop an event that comes less than ``period`` µs after its pixel's reference event.

    The reference is the pixel's last *kept* event, or — with
    ``restart_on_dropped`` — its last event of any kind (then a pixel firing
    faster than the period stays silent until it pauses for a whole period).
    An event exactly ``period`` µs after the reference is kept.

    Parameters
    ----------
    t, x, y : ndarray
        Event columns.
    last : ndarray, int64, flat (W*H)
        Per-pixel reference times; updated in place.
    width : int
        Sensor width.
    period : int
        Refractory period in µs.
    restart_on_dropped : bool
        Whether dropped events also restart the period.
    keep : ndarray, uint8
        Receives one decision per event.
    """
    w = np.uint64(width)
    for i in range(t.shape[0]):
        keep[i] = np.uint8(_passes(t, x, y, last, w, period, restart_on_dropped, np.uint64(i)))


@numba.njit(cache=True, nogil=True)
def filter_refractory(t, x, y, p, last, width, period, restart_on_dropped, out, at=0):
    """:func:`decide_refractory`, writing the kept events to ``out`` from slot ``at`` on; returns their number."""
    src = (t, x, y, p)
    dst = columns(out)
    w = np.uint64(width)
    n = np.uint64(t.shape[0])
    j = np.uint64(at)
    i = U0
    while i + U4 <= n:
        j1 = j + _passes(t, x, y, last, w, period, restart_on_dropped, i)
        j2 = j1 + _passes(t, x, y, last, w, period, restart_on_dropped, i + U1)
        j3 = j2 + _passes(t, x, y, last, w, period, restart_on_dropped, i + U2)
        j4 = j3 + _passes(t, x, y, last, w, period, restart_on_dropped, i + U3)
        store4(src, i, dst, j, j1, j2, j3)
        j = j4
        i += U4
    while i < n:
        kept = _passes(t, x, y, last, w, period, restart_on_dropped, i)
        store1(src, i, dst, j)
        j += kept
        i += U1
    return np.int64(j) - at


# the kernels here embed the helpers of these files (see drop_stale_cache)
drop_stale_cache(cached_kernels(globals()), [_compact.__file__])
