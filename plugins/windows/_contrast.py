"""Numba kernels of contrast-based windowing (CBW): the contrast of every sliding-window position in two passes.

The paper's contrast of a window ``[w, w + T)`` is the number of its events that
have at least one event of the opposite polarity within ``rho`` pixels (Chebyshev
distance) inside the same window. Recounting it per window position costs
``O(positions x events)``. Window starts are ``a + k*step``; event ``i`` lies in
window ``k`` exactly when ``kb_i < k <= ka_i`` with ``ka = floor((t - a) / step)``
and ``kb = floor((t - T - a) / step)``. Let ``prev`` be its latest opposite-polarity
neighbour at or before it and ``next`` the earliest one at or after it (in event
order). ``i`` lies in a window without any opposite neighbour exactly for
``k`` in the *gap* ``[g0, e)`` with ``g0 = max(kb_i, ka_prev) + 1`` and
``e = max(min(ka_i, kb_next) + 1, g0)`` (one interval: the latest past and the
earliest future neighbour cover the most). So

    contrast(k) = events in window k - events whose gap holds k,

the second term a difference array with ``-1`` at ``g0`` and ``+1`` at ``e`` per event.

How it is laid out, and why (each measured in A/B runs; figures in docs/representations.md):

* **Segments.** ``ka`` and ``kb`` only change at the times ``a + k*step`` and
  ``a + T + k*step``; a galloping search finds where (:func:`segments`, one row of
  :data:`SEGMENT` per run of events with constant ``ka, kb``). The per-event loops
  then hold both as constants, and the events in window ``k`` come from the same
  table (no binary search per position).
* **Two cell indices per event** (:func:`pack`, a vectorised pass): the first
  cell of the event's row in its own polarity's plane and of its column in the
  other plane, side by side (uint16 while both planes have at most 65535 cells,
  else uint32), in per-thread buffers reused between calls (:func:`scratch_for`).
  Two 16-bit loads need no mask and shift registers in the loops (the packed
  ``row | col << 16`` before did).
* **Two passes over per-pixel maps of window indices** (int32, sized to the ROI
  plus a ``rho`` border, one plane per polarity: 31 KB for a 60x60 ROI). Within a
  pass the value written is monotone (``ka`` rises forward, ``kb`` falls
  backward), so "the latest write wins" equals "the max (min) over the
  neighbourhood": each event writes its value into the ``2 rho + 1`` cells of
  its row and reads the ``2 rho + 1`` cells of its column in the other plane. The
  forward pass stores ``g0`` per event; the backward pass finds ``e`` and updates
  the difference array.
* **No unpredictable branches.** The selects are written in 32-bit arithmetic and
  zero-extended into indices; LLVM's x86 "cmov to branch" pass then leaves them as
  ``cmov`` (it converted the 64-bit form in the per-segment loops into a branch
  taken about half the time: 1.7x slower overall). Indices are unsigned, so numba
  emits no negative-index wrap-around.
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import numba
import numpy as np

from evsort.inspection.layout import Layout

#: Map value before any event of a pass: no neighbour before (forward) / after (backward).
_NONE_BEFORE = np.int32(-(2**30))
_NONE_AFTER = np.int32(2**30)

#: One row per run of events with constant window indices: the run's first event, ``ka`` and ``kb``. The table ends
#: with a row whose ``start`` is the number of events.
SEGMENT = Layout("CBW segment", ("start", "ka", "kb"))
(SEG_START, SEG_KA, SEG_KB) = SEGMENT.offsets()
SEGMENT.verify(globals(), "SEG_")
SEG_COLUMNS = SEGMENT.size


class Grid(NamedTuple):
    """The window positions searched and the ROI they are counted over (µs, pixels).

    Windows ``[start_us + k*step_us, start_us + k*step_us + window_us)`` for
    ``k < positions``; neighbours lie within ``rho`` pixels in x and in y on a
    ``width x height`` ROI.
    """

    width: int
    height: int
    rho: int
    window_us: int
    start_us: int
    step_us: int
    positions: int


class _Maps(NamedTuple):
    """Geometry of the two padded per-pixel planes."""

    pw: int  # padded row length
    plane: int  # cells per plane
    rho: int


@numba.njit(cache=True, nogil=True, inline="always")
def _u(i):
    """``i`` (>= 0) as an unsigned index: numba then skips its negative-index wrap-around."""
    return np.uint64(i)


@numba.njit(cache=True, nogil=True, inline="always")
def _z(i):
    """A non-negative 32-bit value zero-extended into an index (keeps the selects before it branch-free)."""
    return np.uint64(np.uint32(i))


@numba.njit(cache=True, nogil=True)
def pack(x, y, p, maps, cells):
    """``cells[2i]``: first cell of event ``i``'s row in its own plane; ``cells[2i + 1]``: of its column in the other.

    Plane 0 holds OFF events, plane 1 ON events; the row starts ``rho`` rows below the
    neighbourhood's corner, the column ``rho`` columns right of it.
    """
    pw, plane, rho = maps
    row0 = rho * pw
    for i in range(x.shape[0]):
        corner = np.int64(y[i]) * pw + np.int64(x[i])
        own = np.int64(p[i] > 0) * plane
        cells[2 * i] = corner + row0 + own
        cells[2 * i + 1] = corner + rho + plane - own


@numba.njit(cache=True, nogil=True)
def _lower_bound(t, lo, value):
    """First index ``>= lo`` with ``t[index] >= value`` (``t`` sorted): galloping right from ``lo``, then halving."""
    n = t.shape[0]
    if lo >= n or t[lo] >= value:
        return lo
    step = 1
    while lo + step < n and t[lo + step] < value:
        lo += step
        step *= 2
    hi = min(lo + step, n)
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if t[mid] < value:
            lo = mid
        else:
            hi = mid
    return hi


@numba.njit(cache=True, nogil=True)
def _bound_near(t, guess, lo, value):
    """:func:`_lower_bound` from ``lo`` for a boundary expected near ``guess``: gallops left or right of the guess.

    Consecutive bins hold about as many events, so the previous bin's count is a
    good guess: a few probes instead of a search from ``lo``.
    """
    g = min(guess, t.shape[0])
    if g > lo and t[g - 1] >= value:
        hi = g - 1  # t[hi] >= value: the answer is in [lo, hi]
        step = 1
        while hi - step > lo and t[hi - step] >= value:
            hi -= step
            step *= 2
        below = max(hi - step, lo)
        if t[below] >= value:
            return below
        while hi - below > 1:
            mid = (below + hi) >> 1
            if t[mid] < value:
                below = mid
            else:
                hi = mid
        return hi
    return _lower_bound(t, max(g - 1, lo), value)


@numba.njit(cache=True, nogil=True)
def segments(t, grid):
    """The :data:`SEGMENT` table of ``t`` (sorted, ``t[0] >= start_us``): runs of constant ``(ka, kb)``, in order.

    Every bin ``k = 0 .. ka(t[-1])`` gets one row (two when ``step`` does not divide
    ``T``: ``kb`` rises ``T mod step`` µs into the bin), empty runs included, so
    the table also gives the first event of every window position.
    """
    a, window, step = grid.start_us, grid.window_us, grid.step_us
    rest = window % step
    whole = window // step
    n = t.shape[0]
    n_bins = (t[n - 1] - a) // step + 1
    out = np.empty((2 * n_bins + 1, SEG_COLUMNS), dtype=np.int64)
    m = 0
    lo = 0
    per_bin = 0
    for k in range(n_bins):
        s = a + k * step
        first = _bound_near(t, lo + per_bin, lo, s)
        per_bin = first - lo
        lo = first
        if rest:
            out[m, SEG_START] = lo
            out[m, SEG_KA] = k
            out[m, SEG_KB] = k - whole - 1
            m += 1
            lo = _lower_bound(t, lo, s + rest)
        out[m, SEG_START] = lo
        out[m, SEG_KA] = k
        out[m, SEG_KB] = k - whole
        m += 1
    out[m, SEG_START] = n
    out[m, SEG_KA] = n_bins
    out[m, SEG_KB] = n_bins - whole
    return out[: m + 1]


@numba.njit(cache=True, nogil=True)
def _forward(cells, seg, maps, seen, g0):
    """Per event, the first window of its gap: ``g0 = max(1 +`` the latest ``ka`` of an opposite-polarity neighbour
    at or before it, the first window after the one it left, ``0)``."""
    pw, _, rho = maps
    upw = _u(pw)
    side = 2 * rho + 1
    for j in range(seg.shape[0] - 1):
        lo, hi = seg[j, SEG_START], seg[j + 1, SEG_START]
        v = np.int32(seg[j, SEG_KA] + 1)
        start = np.int32(max(seg[j, SEG_KB] + 1, 0))
        if rho == 1:  # the paper's neighbourhood, unrolled
            for i in range(lo, hi):
                row = _u(cells[_u(2 * i)])
                col = _u(cells[_u(2 * i + 1)])
                seen[row] = v
                seen[row + _u(1)] = v
                seen[row + _u(2)] = v
                b = max(max(seen[col], seen[col + upw]), seen[col + _u(2) * upw])
                g0[_u(i)] = max(b, start)
        else:
            for i in range(lo, hi):
                row = _u(cells[_u(2 * i)])
                col = _u(cells[_u(2 * i + 1)])
                for d in range(side):
                    seen[row + _u(d)] = v
                b = start
                for d in range(side):
                    b = max(b, seen[col + _u(d) * upw])
                g0[_u(i)] = b


@numba.njit(cache=True, nogil=True)
def _backward(cells, seg, maps, seen, g0, last, diff):
    """Finish each event's gap ``[g0, e)`` from the earliest ``kb`` of an opposite neighbour at or after it.

    ``diff[g0] -= 1`` and ``diff[e] += 1`` (an empty gap has ``e == g0``);
    ``e <= last + 1`` unless ``g0`` is past the last window. The inner loops count
    down with ``while`` (a reversed ``range`` kept two induction variables and
    spilled registers in this loop).
    """
    pw, _, rho = maps
    upw = _u(pw)
    side = 2 * rho + 1
    for j in range(seg.shape[0] - 2, -1, -1):
        lo, hi = seg[j, SEG_START], seg[j + 1, SEG_START]
        end = np.int32(min(seg[j, SEG_KA], last) + 1)  # the gap ends by the event's own last window
        v = np.int32(seg[j, SEG_KB] + 1)
        i = hi
        if rho == 1:
            while i > lo:
                i -= 1
                row = _u(cells[_u(2 * i)])
                col = _u(cells[_u(2 * i + 1)])
                seen[row] = v
                seen[row + _u(1)] = v
                seen[row + _u(2)] = v
                after = min(min(seen[col], seen[col + upw]), seen[col + _u(2) * upw])
                g = g0[_u(i)]
                e = max(min(end, after), g)
                diff[_z(g)] -= 1
                diff[_z(e)] += 1
        else:
            while i > lo:
                i -= 1
                row = _u(cells[_u(2 * i)])
                col = _u(cells[_u(2 * i + 1)])
                for d in range(side):
                    seen[row + _u(d)] = v
                after = end
                for d in range(side):
                    after = min(after, seen[col + _u(d) * upw])
                g = g0[_u(i)]
                e = max(after, g)
                diff[_z(g)] -= 1
                diff[_z(e)] += 1


@numba.njit(cache=True, nogil=True)
def curve_from_segments(seg, diff, n, counts):
    """``counts[k]`` = events in window ``k`` (from the segment table) + the running sum of ``diff``."""
    n_pos = counts.shape[0]
    first_in = np.full(n_pos, n, dtype=np.int64)  # first event with ka >= k
    first_out = np.full(n_pos, n, dtype=np.int64)  # first event with kb >= k (it left window k)
    for j in range(seg.shape[0] - 2, -1, -1):
        ka, kb, lo = seg[j, SEG_KA], seg[j, SEG_KB], seg[j, SEG_START]
        if ka < n_pos:
            first_in[ka] = lo
        if 0 <= kb < n_pos:
            first_out[kb] = lo
    run = np.int64(0)
    for k in range(n_pos):
        run += diff[k]
        counts[k] = first_out[k] - first_in[k] + run


class Scratch(NamedTuple):
    """Per-event work arrays of :func:`contrast_curve_kernel`: two cell indices per event (``cells``, uint16 while
    both planes have at most 65535 cells, ROIs up to about 125 x 125, else uint32) and the forward pass's first
    gap window per event (``g0``, int32)."""

    cells: np.ndarray
    g0: np.ndarray


_per_thread = threading.local()


def scratch_for(n: int, grid: Grid) -> Scratch:
    """:class:`Scratch` for at least ``n`` events on ``grid``, reused by later calls in the same thread.

    Fresh arrays cost more than the kernel's forward pass: the first touch of their
    pages took 0.85 of 3.1 ms for a 229k-event sample (A/B, same run). The buffers
    grow to the largest sample seen (8 bytes an event for ROIs up to ~125 x 125)
    and stay per thread, so kernels in several threads never share one; they are
    handed out whole (the kernel takes the part it needs). The cell dtype is
    chosen here so that only the one in use gets compiled.
    """
    pw = int(grid.width) + 2 * int(grid.rho)
    cell_bytes = 2 if 2 * pw * (int(grid.height) + 2 * int(grid.rho)) <= 0xFFFF else 4
    held: Scratch | None = getattr(_per_thread, "scratch", None)
    if held is None or held.g0.shape[0] < n or held.cells.itemsize != cell_bytes:
        size = max(int(n), 2 * held.g0.shape[0] if held is not None else 0)
        held = Scratch(np.empty(2 * size, np.uint16 if cell_bytes == 2 else np.uint32), np.empty(size, np.int32))
        _per_thread.scratch = held
    return held


@numba.njit(cache=True, nogil=True)
def contrast_curve_kernel(t, x, y, p, grid, scratch, counts):
    """Contrast of every window of ``grid`` (a :class:`Grid`) into ``counts`` (int64, ``grid.positions``).

    ``t`` sorted; events before the first window or after the last may be present (the kernel cuts them off
    itself: two numpy ``searchsorted`` calls and an ``Events`` slice cost the caller ~20 µs a call).
    ``scratch`` is a :class:`Scratch` for at least the events inside the windows (:func:`scratch_for`).
    """
    i0 = np.searchsorted(t, grid.start_us)
    i1 = np.searchsorted(t, grid.start_us + (grid.positions - 1) * grid.step_us + grid.window_us)
    n = i1 - i0
    if n <= 0:
        counts[:] = 0
        return
    t, x, y, p = t[i0:i1], x[i0:i1], y[i0:i1], p[i0:i1]
    pw = grid.width + 2 * grid.rho
    maps = _Maps(pw, pw * (grid.height + 2 * grid.rho), grid.rho)
    cells, g0 = scratch.cells[: 2 * n], scratch.g0[:n]
    last = grid.positions - 1
    seg = segments(t, grid)
    pack(x, y, p, maps, cells)
    seen = np.full(2 * maps.plane, _NONE_BEFORE, dtype=np.int32)
    _forward(cells, seg, maps, seen, g0)
    seen[:] = _NONE_AFTER
    diff = np.zeros(max(seg[-1, SEG_KA], grid.positions) + 2, dtype=np.int32)
    _backward(cells, seg, maps, seen, g0, last, diff)
    curve_from_segments(seg, diff, n, counts)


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
