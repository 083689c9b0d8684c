"""Numba kernels of contrast-based windowing (CBW): the contrast of every sliding-window position in two passes.

The paper's contrast of a window ``[w, w + T)`` is the number of its events that
have at least one event of the opposite polarity within ``rho`` pixels (Chebyshev
distance) inside the same window. Recounting it per window position costs
``O(positions x events)``. Window starts are ``a + k*step``; event ``i`` lies in
window ``k`` exactly when ``kb_i < k <= ka_i`` with ``ka = floor((t - a) / step)``
and ``kb = floor((t - T - a) / step)``. Let ``prev`` be its latest opposite-polarity
neighbour at or before it and ``next`` the earliest one at or after it (in event
order). ``i`` lies in a window without any opposite neighbour exactly for
``k`` in the *gap* ``(max(kb_i, ka_prev), min(ka_i, kb_next)]`` (one interval:
the latest past and the earliest future neighbour cover the most). So

    contrast(k) = events in window k - events whose gap holds k,

where the first term is two binary searches per position and the second a
difference array with one interval per event. ``ka_prev`` and ``kb_next`` come
from a forward and a backward pass over per-pixel maps of window indices
(int32, sized to the ROI plus a ``rho`` border, one plane per polarity: 31 KB for
a 60x60 ROI, so they stay in L1/L2). Within a pass the value written is monotone
(``ka`` rises forward, ``kb`` falls backward), so "the latest write wins" equals
"the max (min) over the neighbourhood": each event writes its value into the
``2 rho + 1`` cells of its row and reads the ``2 rho + 1`` cells of its column in
the other polarity's plane (``3 + 3`` accesses instead of ``9 + 1``). Indices are
cast to unsigned before indexing so numba emits no negative-index wrap-around.
"""

from __future__ import annotations

import numba
import numpy as np

#: Map value before any event of a pass: no neighbour before (forward) / after (backward).
_NONE_BEFORE = -(2**30)
_NONE_AFTER = 2**30


@numba.njit(cache=True, nogil=True, inline="always")
def _u(i):
    """``i`` as an unsigned index: numba then skips its negative-index wrap-around (all indices here are >= 0)."""
    return np.uint64(i)


@numba.njit(cache=True, nogil=True, inline="always")
def _cells(x, y, p, pw, plane, rho):
    """First cell of the event's row in its own polarity's plane and of its column in the other plane."""
    corner = np.int64(y) * pw + np.int64(x)  # top-left cell of the neighbourhood in the padded map
    on = p > 0
    return corner + rho * pw + (plane if on else 0), corner + rho + (0 if on else plane)


@numba.njit(cache=True, nogil=True)
def _first_bins(t0, a, window, step):
    """``(ka, kb, next_a, next_b)`` of an event at ``t0``: window indices and the times where each next rises."""
    ka = (t0 - a) // step
    kb = (t0 - window - a) // step
    return ka, kb, a + (ka + 1) * step, a + window + (kb + 1) * step


@numba.njit(cache=True, nogil=True)
def _forward(t, x, y, p, pw, plane, rho, window, a, step, gap_start, seen):
    """Gap start ``max(kb, ka_prev) + 1`` (clamped at 0) of every event into ``gap_start``; returns the last bins."""
    ka, kb, next_a, next_b = _first_bins(t[0], a, window, step)
    side = 2 * rho + 1
    for i in range(t.shape[0]):
        ti = t[i]
        while ti >= next_a:
            ka += 1
            next_a += step
        while ti >= next_b:
            kb += 1
            next_b += step
        row, col = _cells(x[i], y[i], p[i], pw, plane, rho)
        v = np.int32(ka)
        if rho == 1:  # the paper's neighbourhood, unrolled
            seen[_u(row)] = v
            seen[_u(row + 1)] = v
            seen[_u(row + 2)] = v
            before = max(max(seen[_u(col)], seen[_u(col + pw)]), seen[_u(col + 2 * pw)])
        else:
            for d in range(side):
                seen[_u(row + d)] = v
            before = np.int32(_NONE_BEFORE)
            for d in range(side):
                before = max(before, seen[_u(col + d * pw)])
        gap_start[i] = max(max(kb, np.int64(before)) + 1, 0)
    return ka, kb, next_a, next_b


@numba.njit(cache=True, nogil=True)
def _backward(t, x, y, p, pw, plane, rho, window, a, step, gap_start, seen, bins, last, diff):
    """Close each event's gap at ``min(ka, kb_next)`` (clamped to the last window) into the difference array.

    The forward pass's neighbourhood code with min for max: one helper writing ``-kb`` and taking a max measured
    ~25 % slower in A/B runs, so the two stay written out.
    """
    ka, kb, next_a, next_b = bins
    side = 2 * rho + 1
    for i in range(t.shape[0] - 1, -1, -1):
        ti = t[i]
        while ti < next_a - step:
            ka -= 1
            next_a -= step
        while ti < next_b - step:
            kb -= 1
            next_b -= step
        row, col = _cells(x[i], y[i], p[i], pw, plane, rho)
        v = np.int32(kb)
        if rho == 1:
            seen[_u(row)] = v
            seen[_u(row + 1)] = v
            seen[_u(row + 2)] = v
            after = min(min(seen[_u(col)], seen[_u(col + pw)]), seen[_u(col + 2 * pw)])
        else:
            for d in range(side):
                seen[_u(row + d)] = v
            after = np.int32(_NONE_AFTER)
            for d in range(side):
                after = min(after, seen[_u(col + d * pw)])
        g0 = np.int64(gap_start[i])
        g1 = min(min(ka, np.int64(after)), last)
        gap = np.int64(g0 <= g1)  # branch-free: an empty gap adds 0 at two harmless cells
        diff[_u(min(g0, last + 1))] -= gap
        diff[_u(max(g1 + 1, 0))] += gap


@numba.njit(cache=True, nogil=True)
def contrast_curve_kernel(t, x, y, p, width, height, rho, window, a, step, n_pos, counts):
    """Contrast of the windows ``[a + k*step, a + k*step + window)``, ``k < n_pos``, into ``counts`` (int64).

    ``t`` sorted with ``t[0] >= a``; events after all windows may be present (they count nowhere).
    """
    n = t.shape[0]
    last = n_pos - 1
    pw = width + 2 * rho
    plane = pw * (height + 2 * rho)
    diff = np.zeros(n_pos + 1, dtype=np.int64)
    if n:
        gap_start = np.empty(n, dtype=np.int32)
        seen = np.full(2 * plane, _NONE_BEFORE, dtype=np.int32)
        bins = _forward(t, x, y, p, pw, plane, rho, window, a, step, gap_start, seen)
        seen[:] = _NONE_AFTER
        _backward(t, x, y, p, pw, plane, rho, window, a, step, gap_start, seen, bins, last, diff)
    starts = a + step * np.arange(n_pos)
    inside = np.searchsorted(t, starts + window) - np.searchsorted(t, starts)
    run = np.int64(0)
    for k in range(n_pos):
        run += diff[k]
        counts[k] = inside[k] + run


@numba.njit(cache=True, nogil=True)
def contrast_of_window_reference(t, x, y, p, rho, t0, t1):
    """The paper's Eq. 4 counted directly over the events of ``[t0, t1)``: O(n^2), for tests only."""
    c = 0
    for i in range(t.shape[0]):
        if t[i] < t0 or t[i] >= t1:
            continue
        for j in range(t.shape[0]):
            if t[j] < t0 or t[j] >= t1 or p[j] == p[i]:
                continue
            if abs(np.int64(x[j]) - np.int64(x[i])) <= rho and abs(np.int64(y[j]) - np.int64(y[i])) <= rho:
                c += 1
                break
    return c
