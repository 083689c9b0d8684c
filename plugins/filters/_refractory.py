"""Numba kernel of the per-pixel refractory-period filter."""

from __future__ import annotations

import numba
import numpy as np

from evsort.plugins.filters._compact import compact

#: Initial "last event" time of every pixel: long ago, ``t - NEVER`` cannot overflow.
NEVER = np.int64(-(2**62))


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
        # unsigned index: no wrap-around check; unconditional store: no mispredicted branch
        c = np.uint64(y[i]) * w + np.uint64(x[i])
        ti = t[i]
        prev = last[c]
        ok = ti - prev >= period
        keep[i] = 1 if ok else 0
        last[c] = ti if (ok or restart_on_dropped) else prev


@numba.njit(cache=True, nogil=True)
def filter_refractory(t, x, y, p, last, width, period, restart_on_dropped, keep, out_t, out_x, out_y, out_p, at=0):
    """:func:`decide_refractory` then compaction into ``out_*[at:]``; returns the number kept."""
    decide_refractory(t, x, y, last, width, period, restart_on_dropped, keep)
    return compact(t, x, y, p, keep, out_t, out_x, out_y, out_p, at)
