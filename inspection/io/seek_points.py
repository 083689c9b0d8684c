"""Seek points that readers of row-addressable formats hand on while reading.

A format whose events can be re-read from a row (a NumPy array, an HDF5 dataset,
a record of fixed size, a packet or a line start) gets its points from the
decoded times of each chunk: one every :data:`SEEK_POINT_EVENTS` events, moved
back to the first event of its time, so resuming there streams *exactly* the
events at or after the point's time. A point whose time equals the last time
of the previous chunk is dropped (events of that time lie before it).
"""

from __future__ import annotations

import numpy as np

__all__ = ["SEEK_POINT_EVENTS", "RECORD_TOKEN_BITS", "record_token", "row_points"]

#: events between the seek points handed on while reading (a seek decodes at most this many before its target)
SEEK_POINT_EVENTS = 1 << 15
#: bits of a record index in the seek token of a fixed-record format; the 32-bit time wraps before it lie above
RECORD_TOKEN_BITS = 40


def record_token(reader, token: int, n_records: int) -> tuple[int, int]:
    """``(record, wraps)`` of a seek token of a fixed-record format (AEDAT 2.0, DAT), refused outside the file."""
    token = int(token)
    record = token & ((1 << RECORD_TOKEN_BITS) - 1)
    if token < 0 or record >= n_records:
        raise reader.error(f"seek point {token} lies outside the {n_records} records")
    return record, token >> RECORD_TOKEN_BITS


def row_points(t: np.ndarray, t_before: int | None, every: int = SEEK_POINT_EVENTS) -> tuple[np.ndarray, np.ndarray]:
    """Seek points of one chunk: ``(times, indices into the chunk)``, int64.

    Parameters
    ----------
    t : numpy.ndarray
        The chunk's event times (non-decreasing; a chunk that is not yields no points).
    t_before : int or None
        Time of the last event before the chunk (None at the start of the recording).
    every : int
        Events between candidate points.
    """
    n = len(t)
    if n == 0 or (n > 1 and bool(np.any(t[1:] < t[:-1]))):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    k = np.searchsorted(t, t[np.arange(0, n, every)], "left")  # the first event of each candidate's time
    k = np.unique(k)
    if t_before is not None and k[0] == 0 and int(t[0]) <= int(t_before):
        k = k[1:]
    return np.asarray(t[k], np.int64), k.astype(np.int64)
