"""Shared numba kernels and buffers: writing kept events; the per-pixel and polarity filters.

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
:class:`OutputColumns` hands every packet a stretch of larger columns, so one
allocation serves many packets and the packet's events are four slices. A stretch
is never written again while any packet of its block is still referenced, so
downstream stages and sinks may keep a packet as long as they like.
"""

from __future__ import annotations

import sys

import numba
import numpy as np

from evsort.inspection.events import P_DTYPE, T_DTYPE, XY_DTYPE, Events

#: Bytes per event in an output buffer: t (8), x (2), y (2), p (1) — see :func:`columns`.
EVENT_BYTES = 13

_new = object.__new__

U0 = np.uint64(0)
U1 = np.uint64(1)
U2 = np.uint64(2)
U3 = np.uint64(3)
U4 = np.uint64(4)


@numba.njit(nogil=True)
def columns(out):
    """The four output columns inside a uint8 buffer of ``13 * cap`` bytes: t, x, y, p, one after the other.

    Kernels take one buffer instead of four arrays: every array argument of a numba
    call costs ~0.1 µs of unboxing per packet.
    """
    cap = out.shape[0] // EVENT_BYTES
    return (out[: 8 * cap].view(np.int64), out[8 * cap : 10 * cap].view(np.uint16),
            out[10 * cap : 12 * cap].view(np.uint16), out[12 * cap : 13 * cap].view(np.int8))


@numba.njit(nogil=True)
def store4(src, i, dst, j0, j1, j2, j3):
    """Copy events ``i .. i+3`` of ``src`` to slots ``j0 .. j3`` of ``dst``, column by column (stores pair up).

    ``src`` and ``dst`` are ``(t, x, y, p)`` column tuples (``dst`` as :func:`columns` returns it).
    """
    t, x, y, p = src
    out_t, out_x, out_y, out_p = dst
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
def store1(src, i, dst, j):
    """Copy event ``i`` of ``src`` to slot ``j`` of ``dst`` (column tuples as in :func:`store4`)."""
    t, x, y, p = src
    out_t, out_x, out_y, out_p = dst
    out_t[j] = t[i]
    out_x[j] = x[i]
    out_y[j] = y[i]
    out_p[j] = p[i]


@numba.njit(nogil=True)
def _pixel_keep(x, y, pixels, w, keep_value, i):
    inside = pixels[np.uint64(y[i]) * w + np.uint64(x[i])] != 0
    return U1 if inside == keep_value else U0


@numba.njit(cache=True, nogil=True)
def filter_by_pixel(t, x, y, p, pixels, width, keep_value, out, at=0):
    """Write the events with ``(pixels[y*width + x] != 0) == keep_value`` to ``out`` from slot ``at`` on; return their
    number."""
    src = (t, x, y, p)
    dst = columns(out)
    w = np.uint64(width)
    n = np.uint64(t.shape[0])
    j = np.uint64(at)
    i = U0
    while i + U4 <= n:
        j1 = j + _pixel_keep(x, y, pixels, w, keep_value, i)
        j2 = j1 + _pixel_keep(x, y, pixels, w, keep_value, i + U1)
        j3 = j2 + _pixel_keep(x, y, pixels, w, keep_value, i + U2)
        j4 = j3 + _pixel_keep(x, y, pixels, w, keep_value, i + U3)
        store4(src, i, dst, j, j1, j2, j3)
        j = j4
        i += U4
    while i < n:
        store1(src, i, dst, j)
        j += _pixel_keep(x, y, pixels, w, keep_value, i)
        i += U1
    return np.int64(j) - at


@numba.njit(cache=True, nogil=True)
def filter_by_polarity(t, x, y, p, want, out, at=0):
    """Write the events with ``p == want`` to ``out`` from slot ``at`` on; return their number."""
    src = (t, x, y, p)
    dst = columns(out)
    n = np.uint64(t.shape[0])
    j = np.uint64(at)
    i = U0
    while i + U4 <= n:
        j1 = j + (U1 if p[i] == want else U0)
        j2 = j1 + (U1 if p[i + U1] == want else U0)
        j3 = j2 + (U1 if p[i + U2] == want else U0)
        j4 = j3 + (U1 if p[i + U3] == want else U0)
        store4(src, i, dst, j, j1, j2, j3)
        j = j4
        i += U4
    while i < n:
        store1(src, i, dst, j)
        j += U1 if p[i] == want else U0
        i += U1
    return np.int64(j) - at


class OutputColumns:
    """Output columns shared by the packets one stage emits.

    :meth:`reserve` gives the offset where a kernel may write up to ``n`` events into
    :attr:`buf` (laid out as :func:`columns`); :meth:`events` wraps the ``m`` it kept
    and moves the free space past them. :attr:`t`, :attr:`x`, :attr:`y`, :attr:`p`
    are the same columns as numpy views.

    The four columns are views of one byte buffer, and every packet handed out
    holds a reference to it. When none is left — downstream dropped every packet,
    the usual case in a streaming pipeline — :meth:`reserve` starts over at the
    front, so the next packet is written into memory that is still in the cache
    (~5 % faster on 500 µs packets). When packets are kept, a full block is simply
    left to them and a new one allocated.

    Parameters
    ----------
    block : int
        Events per block (a bigger packet gets a block of its own size). The default,
        32 768 events (~430 kB), serves ~14 packets of 2 400 events and stays small
        next to the L2 cache the kernels' maps live in.
    """

    __slots__ = ("t", "x", "y", "p", "buf", "used", "block", "_free_refs")

    def __init__(self, block: int = 1 << 15):
        self.block = int(block)
        self.buf = None
        self._alloc(0)

    def _alloc(self, size: int) -> None:
        buf = np.empty(EVENT_BYTES * size, np.uint8)  # the layout of columns(); t first keeps it 8-byte aligned
        self.t = buf[: 8 * size].view(T_DTYPE)
        self.x = buf[8 * size : 10 * size].view(XY_DTYPE)
        self.y = buf[10 * size : 12 * size].view(XY_DTYPE)
        self.p = buf[12 * size :].view(P_DTYPE)
        self.buf = buf
        del buf
        self.used = 0
        # references to the buffer when no packet holds it: ours, the four columns', getrefcount's own
        self._free_refs = sys.getrefcount(self.buf)

    def reserve(self, n: int) -> int:
        """Offset from which ``n`` events fit."""
        if sys.getrefcount(self.buf) == self._free_refs:
            self.used = 0
        if self.used + n > self.t.shape[0]:
            self._alloc(max(self.block, n))
        return self.used

    def events(self, start: int, m: int, width: int, height: int) -> Events:
        """The ``m`` events written from ``start`` (views); later packets go after them."""
        end = start + m
        self.used = end
        # Events._trusted, written out: this runs once per packet and stage
        e = _new(Events)
        e.t, e.x, e.y, e.p = self.t[start:end], self.x[start:end], self.y[start:end], self.p[start:end]
        e.width, e.height = width, height
        return e
