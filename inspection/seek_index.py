"""Seek points of a recording, so that a seek re-opens the file near the target instead of at its start.

A seek point is ``(t, token)``: re-opening the reader with
:meth:`~evsort.inspection.io.base.Reader.resume_at` ``(token)`` streams every
event at or after ``t`` (and possibly some before). AEDAT4 files carry such
points in their data table (:meth:`~evsort.inspection.io.base.Reader.packet_index`,
read once up front); readers that can resume but have no table hand points on
from the chunks they read (:meth:`~evsort.inspection.io.base.Reader.resume_points`),
so the index fills while the recording is read once — by the GUI's timeline
scan in the background, and by the player itself.

Points are thinned to one per :data:`MIN_SPACING_US` of stream time: a seek then
decodes at most that span before its target, and an hour of recording keeps
at most a few hundred thousand points.
"""

from __future__ import annotations

import threading

import numpy as np

__all__ = ["SeekIndex", "MIN_SPACING_US"]

#: Closest spacing of kept seek points (stream time).
MIN_SPACING_US = 20_000


def _thin(t: np.ndarray, token: np.ndarray, last_t: int | None, spacing: int) -> tuple[np.ndarray, np.ndarray]:
    """Keep the first point of each ``spacing`` bin (bins counted from 0), none in ``last_t``'s bin or before."""
    if not len(t):
        return t, token
    b = t // spacing
    keep = np.ones(len(t), bool)
    keep[1:] = b[1:] != b[:-1]
    if last_t is not None:
        keep &= b > last_t // spacing
    return t[keep], token[keep]


class SeekIndex:
    """Seek points of one recording, filled from a file table and/or while reading; safe across threads.

    Parameters
    ----------
    spacing_us : int
        Closest spacing of kept points.
    """

    def __init__(self, spacing_us: int = MIN_SPACING_US):
        self.spacing_us = int(spacing_us)
        self._lock = threading.Lock()
        self._t = np.zeros(0, np.int64)
        self._token = np.zeros(0, np.int64)
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []
        #: True once the points cover the whole recording (a file table, or one complete read).
        self.complete = False
        #: Where the points came from: ``"table"``, ``"reading"`` or ``"none"``.
        self.source = "none"
        #: Latest time a complete forward read reached (points after it come only from further reading).
        self.covered_to: int | None = None

    @classmethod
    def for_reader(cls, reader, spacing_us: int = MIN_SPACING_US) -> "SeekIndex":
        """An index from the reader's file table when it has one, else an empty one to fill while reading."""
        index = cls(spacing_us)
        packet_index = getattr(reader, "packet_index", None)  # a stream that is not a Reader has no table
        table = packet_index() if packet_index is not None else None
        if table is not None:
            index.add(*table)
            index.complete = True
            index.source = "table"
        return index

    def add(self, t: np.ndarray, token: np.ndarray) -> None:
        """Add points (times non-decreasing within the call)."""
        t = np.asarray(t, np.int64)
        token = np.asarray(token, np.int64)
        if not len(t):
            return
        with self._lock:
            if self.source == "none":
                self.source = "reading"
            self._pending.append((t, token))
            if self.covered_to is None or int(t[-1]) > self.covered_to:
                self.covered_to = int(t[-1])

    def add_from_chunk(self, reader, chunk) -> None:
        """Add the points ``reader`` reports for ``chunk`` (nothing for readers that cannot resume)."""
        if self.complete and self.source == "table":
            return
        resume_points = getattr(reader, "resume_points", None)
        pts = resume_points(chunk) if resume_points is not None else None
        if pts is not None:
            self.add(*pts)

    def _merge(self) -> None:
        if not self._pending:
            return
        parts_t = [self._t] + [p[0] for p in self._pending]
        parts_k = [self._token] + [p[1] for p in self._pending]
        self._pending = []
        t = np.concatenate(parts_t)
        token = np.concatenate(parts_k)
        order = np.lexsort((token, t))
        t, token = t[order], token[order]
        # points of the same packet seen twice (the scan and the player read the same file)
        if len(t) > 1:
            first = np.ones(len(t), bool)
            first[1:] = (t[1:] != t[:-1]) | (token[1:] != token[:-1])
            t, token = t[first], token[first]
        self._t, self._token = _thin(t, token, None, self.spacing_us)

    def __len__(self) -> int:
        with self._lock:
            self._merge()
            return int(self._t.shape[0])

    def point_before(self, t_us: int) -> tuple[int, int] | None:
        """The latest point with time < ``t_us``: ``(time, token)``, or None (start from the beginning)."""
        with self._lock:
            self._merge()
            i = int(np.searchsorted(self._t, int(t_us), "left")) - 1
            if i < 0:
                return None
            return int(self._t[i]), int(self._token[i])

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of all points, sorted by time."""
        with self._lock:
            self._merge()
            return self._t.copy(), self._token.copy()
