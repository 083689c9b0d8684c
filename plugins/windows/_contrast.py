"""Numba kernels of contrast-based windowing (CBW): the contrast of every sliding-window position in one pass.

The paper's contrast of a window ``[w, w + T)`` is the number of its events that
have at least one event of the opposite polarity within ``rho`` pixels (Chebyshev
distance) inside the same window. Recounting it per window position costs
``O(positions x events)``. Instead, for each event ``i`` we find the latest
opposite-polarity neighbour at or before it (``t_prev``) and the earliest one at or
after it (``t_next``). Event ``i`` lies in the window starting at ``w`` when
``t_i - T < w <= t_i``; a neighbour ``j`` does when ``t_j - T < w <= t_j``. So ``i``
counts for exactly the starts ``w`` in ``(t_i - T, t_prev] U (t_next - T, t_i]``
(the latest past and the earliest future neighbour give the widest intervals).
Each event adds those (at most two) intervals of window positions to a
difference array, and one prefix sum gives the whole contrast curve: two passes
over the events with ``(2 rho + 1)^2`` reads each, whatever the number of positions.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _scatter(near, base, pw, rho, value):
    """Write ``value`` into the ``(2 rho + 1)^2`` cells of a padded map around flat cell ``base + rho*pw + rho``."""
    if rho == 1:  # the paper's neighbourhood, unrolled (the general loop does not unroll: 2x slower)
        near[base] = value
        near[base + 1] = value
        near[base + 2] = value
        r = base + pw
        near[r] = value
        near[r + 1] = value
        near[r + 2] = value
        r += pw
        near[r] = value
        near[r + 1] = value
        near[r + 2] = value
        return
    for dy in range(2 * rho + 1):
        row = base + dy * pw
        for dx in range(2 * rho + 1):
            near[row + dx] = value


@numba.njit(cache=True, nogil=True)
def contrast_curve_kernel(t, x, y, p, width, height, rho, window, a, step, n_pos, counts):
    """Contrast of the windows ``[a + k*step, a + k*step + window)``, ``k < n_pos``, into ``counts`` (int64).

    ``t`` sorted with ``t[0] >= a``; events after all windows may be present (they count nowhere).

    Event ``i`` lies in window ``k`` exactly when ``kb[i] < k <= ka[i]``, with
    ``ka = floor((t - a) / step)`` and ``kb = floor((t - window - a) / step)`` (both
    follow ``t`` monotonically: no division per event). The nearest opposite
    neighbours are found as event indices with jAER's padded-map trick: each event
    writes its index into the cells around it in its polarity's map, then reads
    its own cell of the opposite map (no bounds checks, no comparisons: the last
    write is the nearest in time).
    """
    n = t.shape[0]
    none = n  # index of the sentinel entries below
    ka = np.empty(n + 1, dtype=np.int64)
    kb = np.empty(n + 1, dtype=np.int64)
    ka[none] = -(2**40)  # no past neighbour: its interval is empty
    kb[none] = 2**40  # no future neighbour: likewise
    nxt = np.empty(n, dtype=np.int32)
    pw = width + 2 * rho
    plane = pw * (height + 2 * rho)
    near = np.full(2 * plane, none, dtype=np.int32)
    # backward pass: kb and the earliest opposite neighbour at or after each event
    if n:
        k = (t[n - 1] - window - a) // step
        for i in range(n - 1, -1, -1):
            while a + k * step > t[i] - window:
                k -= 1
            kb[i] = k
            pol = 1 if p[i] > 0 else 0
            c = (np.int64(y[i]) + rho) * pw + np.int64(x[i]) + rho
            nxt[i] = near[(1 - pol) * plane + c]
            _scatter(near, pol * plane + c - rho * pw - rho, pw, rho, np.int32(i))
    near[:] = none
    diff = np.zeros(n_pos + 1, dtype=np.int64)
    last = n_pos - 1
    k = np.int64(0)
    for i in range(n):
        while a + (k + 1) * step <= t[i]:
            k += 1
        ka[i] = k
        pol = 1 if p[i] > 0 else 0
        c = (np.int64(y[i]) + rho) * pw + np.int64(x[i]) + rho
        prev = near[(1 - pol) * plane + c]
        _scatter(near, pol * plane + c - rho * pw - rho, pw, rho, np.int32(i))
        k0 = max(kb[i] + 1, 0)
        k1 = min(k, last)
        if k0 > k1:
            continue
        e1 = min(k1, ka[prev])  # windows holding i and its latest past neighbour: [k0, e1]
        e2 = max(k0, kb[nxt[i]] + 1)  # ... and its earliest future one: [e2, k1]
        if e1 + 1 >= e2:
            diff[k0] += 1
            diff[k1 + 1] -= 1
        else:
            if e1 >= k0:
                diff[k0] += 1
                diff[e1 + 1] -= 1
            if e2 <= k1:
                diff[e2] += 1
                diff[k1 + 1] -= 1
    run = np.int64(0)
    for j in range(n_pos):
        run += diff[j]
        counts[j] = run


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
