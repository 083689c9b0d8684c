"""Shared numba kernels and buffers: writing kept events, per-pixel and polarity decisions.

How kept events are written
---------------------------
Every event is copied to the next free output slot and the slot advances only when
the event is kept, so no branch depends on the decision. What limits such a loop is
stores: a core commits two stores in one cycle only when they fall in the same cache
line, and the four output columns are four lines apart. So the kernels handle events
four at a time and issue the stores column by column (four ``t``, then four ``x``, …),
which lets them pair — measured ~1.1 instead of ~1.6 ns per event for a plain copy.
Indices are unsigned: numba adds a negative-index wrap-around check to every access
through a signed index.

Where kept events go
--------------------
:class:`OutputColumns` hands every packet a fresh stretch of larger columns, so one
allocation serves many packets and the packet's events are four slices. Stretches
never overlap and are never written again once handed out, so downstream stages and
sinks may keep a packet as long as they like (it keeps its block alive).
"""

from __future__ import annotations

import numba
import numpy as np

from evsort.inspection.events import P_DTYPE, T_DTYPE, XY_DTYPE, Events

U0 = np.uint64(0)
U1 = np.uint64(1)
U2 = np.uint64(2)
U3 = np.uint64(3)
U4 = np.uint64(4)


@numba.njit(nogil=True)
def store4(t, x, y, p, i, out_t, out_x, out_y, out_p, j0, j1, j2, j3):
    """Copy events ``i .. i+3`` to output slots ``j0 .. j3``, column by column (stores pair up)."""
    i1 = i + U1
    i2 = i + U2
    i3 = i + U3
    out_t[j0] = t[i]
    out_t[j1] = t[i1]
    out_t[j2] = t[i2]
    out_t[j3] = t[i3]
    out_x[j0] = x[i]
    out_x[j1] = x[i1]
    out_x[j2] = x[i2]
    out_x[j3] = x[i3]
    out_y[j0] = y[i]
    out_y[j1] = y[i1]
    out_y[j2] = y[i2]
    out_y[j3] = y[i3]
    out_p[j0] = p[i]
    out_p[j1] = p[i1]
    out_p[j2] = p[i2]
    out_p[j3] = p[i3]


@numba.njit(nogil=True)
def store1(t, x, y, p, i, out_t, out_x, out_y, out_p, j):
    out_t[j] = t[i]
    out_x[j] = x[i]
    out_y[j] = y[i]
    out_p[j] = p[i]


@numba.njit(cache=True, nogil=True)
def compact(t, x, y, p, keep, out_t, out_x, out_y, out_p, at=0):
    """Copy the events whose ``keep`` flag is non-zero to ``out_*[at:]``; return their number.

    ``out_*`` need room for ``len(t)`` events from ``at`` on: slots past the kept
    ones may be written too.
    """
    n = np.uint64(t.shape[0])
    j = np.uint64(at)
    i = U0
    while i + U4 <= n:
        j1 = j + (U1 if keep[i] != 0 else U0)
        j2 = j1 + (U1 if keep[i + U1] != 0 else U0)
        j3 = j2 + (U1 if keep[i + U2] != 0 else U0)
        j4 = j3 + (U1 if keep[i + U3] != 0 else U0)
        store4(t, x, y, p, i, out_t, out_x, out_y, out_p, j, j1, j2, j3)
        j = j4
        i += U4
    while i < n:
        store1(t, x, y, p, i, out_t, out_x, out_y, out_p, j)
        j += U1 if keep[i] != 0 else U0
        i += U1
    return np.int64(j) - at


@numba.njit(nogil=True)
def _pixel_keep(x, y, pixels, w, keep_value, i):
    inside = pixels[np.uint64(y[i]) * w + np.uint64(x[i])] != 0
    return U1 if inside == keep_value else U0


@numba.njit(cache=True, nogil=True)
def decide_by_pixel(x, y, pixels, width, keep_value, keep):
    """``keep[i] = (pixels[y*width + x] != 0) == keep_value`` — masks, ROIs, hot pixels."""
    w = np.uint64(width)
    for i in range(x.shape[0]):
        keep[i] = np.uint8(_pixel_keep(x, y, pixels, w, keep_value, i))


@numba.njit(cache=True, nogil=True)
def filter_by_pixel(t, x, y, p, pixels, width, keep_value, out_t, out_x, out_y, out_p, at=0):
    """Write the events with ``(pixels[y*width + x] != 0) == keep_value`` to ``out_*[at:]``; return their number."""
    w = np.uint64(width)
    n = np.uint64(t.shape[0])
    j = np.uint64(at)
    i = U0
    while i + U4 <= n:
        j1 = j + _pixel_keep(x, y, pixels, w, keep_value, i)
        j2 = j1 + _pixel_keep(x, y, pixels, w, keep_value, i + U1)
        j3 = j2 + _pixel_keep(x, y, pixels, w, keep_value, i + U2)
        j4 = j3 + _pixel_keep(x, y, pixels, w, keep_value, i + U3)
        store4(t, x, y, p, i, out_t, out_x, out_y, out_p, j, j1, j2, j3)
        j = j4
        i += U4
    while i < n:
        store1(t, x, y, p, i, out_t, out_x, out_y, out_p, j)
        j += _pixel_keep(x, y, pixels, w, keep_value, i)
        i += U1
    return np.int64(j) - at


@numba.njit(cache=True, nogil=True)
def decide_by_polarity(p, want, keep):
    """``keep[i] = p[i] == want``."""
    for i in range(p.shape[0]):
        keep[i] = 1 if p[i] == want else 0


@numba.njit(cache=True, nogil=True)
def filter_by_polarity(t, x, y, p, want, out_t, out_x, out_y, out_p, at=0):
    """Write the events with ``p == want`` to ``out_*[at:]``; return their number."""
    n = np.uint64(t.shape[0])
    j = np.uint64(at)
    i = U0
    while i + U4 <= n:
        j1 = j + (U1 if p[i] == want else U0)
        j2 = j1 + (U1 if p[i + U1] == want else U0)
        j3 = j2 + (U1 if p[i + U2] == want else U0)
        j4 = j3 + (U1 if p[i + U3] == want else U0)
        store4(t, x, y, p, i, out_t, out_x, out_y, out_p, j, j1, j2, j3)
        j = j4
        i += U4
    while i < n:
        store1(t, x, y, p, i, out_t, out_x, out_y, out_p, j)
        j += U1 if p[i] == want else U0
        i += U1
    return np.int64(j) - at


class OutputColumns:
    """Output columns shared by the packets one stage emits.

    :meth:`reserve` gives the offset where a kernel may write up to ``n`` events;
    :meth:`events` wraps the ``m`` it kept and moves the free space past them. A new
    block is allocated when the current one has no room left; the old one lives as
    long as packets refer to it.

    Parameters
    ----------
    block : int
        Events per block (a bigger packet gets a block of its own size). The default
        (32 768 events, ~430 kB) serves ~14 packets of 2 400 events and stays small
        next to the L2 cache the kernels' maps live in.
    """

    __slots__ = ("t", "x", "y", "p", "used", "block")

    def __init__(self, block: int = 1 << 15):
        self.block = int(block)
        self.t = np.empty(0, T_DTYPE)
        self.x = np.empty(0, XY_DTYPE)
        self.y = np.empty(0, XY_DTYPE)
        self.p = np.empty(0, P_DTYPE)
        self.used = 0

    def reserve(self, n: int) -> int:
        """Offset from which ``n`` events fit."""
        if self.used + n > self.t.shape[0]:
            size = max(self.block, n)
            self.t = np.empty(size, T_DTYPE)
            self.x = np.empty(size, XY_DTYPE)
            self.y = np.empty(size, XY_DTYPE)
            self.p = np.empty(size, P_DTYPE)
            self.used = 0
        return self.used

    def events(self, start: int, m: int, width: int, height: int) -> Events:
        """The ``m`` events written from ``start`` (views); later packets go after them."""
        end = start + m
        self.used = end
        return Events._trusted(self.t[start:end], self.x[start:end], self.y[start:end], self.p[start:end], width, height)


class Scratch:
    """A reusable flag buffer so filters do not allocate one per packet."""

    __slots__ = ("_buf",)

    def __init__(self):
        self._buf = np.empty(0, np.uint8)

    def flags(self, n: int) -> np.ndarray:
        if self._buf.shape[0] < n:
            self._buf = np.empty(max(n, 2 * self._buf.shape[0], 4096), np.uint8)
        return self._buf[:n]


def select(events: Events, keep: np.ndarray, out: OutputColumns | None = None) -> Events:
    """The events whose flag in ``keep`` (uint8 or bool, length n) is set, as new columns (from ``out`` if given)."""
    out = out if out is not None else OutputColumns(0)
    at = out.reserve(len(events))
    m = compact(events.t, events.x, events.y, events.p, keep.view(np.uint8), out.t, out.x, out.y, out.p, at)
    return out.events(at, m, events.width, events.height)
