"""Shared numba kernels: keep-flag compaction and per-pixel mask decisions.

Filters decide first (one ``uint8`` flag per event) and compact second: a branch-free
decision loop followed by a branch-free copy runs faster than one loop whose four
output stores depend on the decision just made (measured 10–15 % here).
"""

from __future__ import annotations

import numba
import numpy as np

from evsort.inspection.events import Events


@numba.njit(cache=True, nogil=True)
def compact(t, x, y, p, keep, out_t, out_x, out_y, out_p):
    """Copy the events whose ``keep`` flag is non-zero to the front of ``out_*``; return their number."""
    j = 0
    for i in range(t.shape[0]):
        out_t[j] = t[i]
        out_x[j] = x[i]
        out_y[j] = y[i]
        out_p[j] = p[i]
        j += 1 if keep[i] != 0 else 0
    return j


@numba.njit(cache=True, nogil=True)
def decide_by_pixel(x, y, pixels, width, keep_value, keep):
    """``keep[i] = (pixels[y*width + x] != 0) == keep_value`` — masks, ROIs, hot pixels."""
    w = np.uint64(width)
    for i in range(x.shape[0]):
        inside = pixels[np.uint64(y[i]) * w + np.uint64(x[i])] != 0
        keep[i] = 1 if inside == keep_value else 0


@numba.njit(cache=True, nogil=True)
def decide_by_polarity(p, want, keep):
    """``keep[i] = p[i] == want``."""
    for i in range(p.shape[0]):
        keep[i] = 1 if p[i] == want else 0


def select(events: Events, keep: np.ndarray) -> Events:
    """The events whose flag in ``keep`` (uint8 or bool, length n) is set, as new columns."""
    out = Output(len(events))
    m = compact(events.t, events.x, events.y, events.p, keep.view(np.uint8), *out.columns)
    return out.events(m, events.width, events.height)


class Scratch:
    """A reusable flag buffer so filters do not allocate one per packet."""

    __slots__ = ("_buf",)

    def __init__(self):
        self._buf = np.empty(0, np.uint8)

    def flags(self, n: int) -> np.ndarray:
        if self._buf.shape[0] < n:
            self._buf = np.empty(max(n, 2 * self._buf.shape[0], 4096), np.uint8)
        return self._buf[:n]


@numba.njit(cache=True, nogil=True)
def filter_by_pixel(t, x, y, p, pixels, width, keep_value, keep, out_t, out_x, out_y, out_p):
    """:func:`decide_by_pixel` then :func:`compact` in one call; returns the number kept."""
    decide_by_pixel(x, y, pixels, width, keep_value, keep)
    return compact(t, x, y, p, keep, out_t, out_x, out_y, out_p)


@numba.njit(cache=True, nogil=True)
def filter_by_polarity(t, x, y, p, want, keep, out_t, out_x, out_y, out_p):
    """:func:`decide_by_polarity` then :func:`compact` in one call; returns the number kept."""
    decide_by_polarity(p, want, keep)
    return compact(t, x, y, p, keep, out_t, out_x, out_y, out_p)


class Output:
    """Output columns for one packet, allocated in Python (cheaper than numba boxing four new arrays).

    ``Output(n).columns`` go to a ``filter_*`` kernel as its ``out_*`` arguments;
    :meth:`events` wraps the first ``m`` kept events.
    """

    __slots__ = ("t", "x", "y", "p")

    def __init__(self, n: int):
        self.t = np.empty(n, np.int64)
        self.x = np.empty(n, np.uint16)
        self.y = np.empty(n, np.uint16)
        self.p = np.empty(n, np.int8)

    @property
    def columns(self):
        return self.t, self.x, self.y, self.p

    def events(self, m: int, width: int, height: int) -> Events:
        return Events(self.t[:m], self.x[:m], self.y[:m], self.p[:m], width, height)
