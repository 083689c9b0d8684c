"""Streaming statistics of a recording: what ``evsort info`` reports.

:class:`RecordingStats` takes a reader's chunks one after the other and keeps only
a few counters, so a recording of any length is summarised in constant memory:
event count, ON/OFF balance, first and last timestamp, mean event rate and the
peak event rate over fixed time bins (by default 1 ms and 10 ms), plus the number
of frames, IMU samples and trigger events beside the events.

The per-event work is one numba pass over the ``t`` and ``p`` columns of a chunk
that updates every bin size at once.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numba
import numpy as np

from .events import Events, RecordingChunk
from .stats_summary import DEFAULT_BINS_US, StatsSummary

#: Marks "no bin started yet" in the bin-start array.
_NO_BIN = np.iinfo(np.int64).min


@numba.njit(cache=True, nogil=True)
def _accumulate(t, p, bin_us, bin_start, bin_count, bin_peak):
    """Count ON events of one chunk and advance the aligned time bins.

    ``bin_start``, ``bin_count`` and ``bin_peak`` (one entry per bin length in
    ``bin_us``) are updated in place; the bins of each length lie on a grid
    aligned to the first event's time rounded down to that length. ``t`` must be
    non-decreasing (the reader guarantees it). Returns the number of ON events.
    """
    n_on = 0
    nb = bin_us.shape[0]
    for i in range(t.shape[0]):
        if p[i] > 0:
            n_on += 1
        ti = t[i]
        for k in range(nb):
            w = bin_us[k]
            if bin_start[k] == _NO_BIN:
                # floor division that is correct for negative times as well
                bin_start[k] = (ti // w) * w
                bin_count[k] = 0
            elif ti >= bin_start[k] + w:
                if bin_count[k] > bin_peak[k]:
                    bin_peak[k] = bin_count[k]
                bin_start[k] += ((ti - bin_start[k]) // w) * w
                bin_count[k] = 0
            bin_count[k] += 1
    return n_on


class RecordingStats:
    """Accumulate statistics chunk by chunk in constant memory.

    Parameters
    ----------
    bins_us : sequence of int
        Bin lengths in µs over which the peak event rate is measured.

    Examples
    --------
    >>> stats = RecordingStats()
    >>> for chunk in reader.chunks():          # doctest: +SKIP
    ...     stats.add(chunk)
    >>> stats.summary().mean_rate_hz          # doctest: +SKIP
    """

    def __init__(self, bins_us: Sequence[int] = DEFAULT_BINS_US):
        bins = np.asarray(sorted({int(b) for b in bins_us}), dtype=np.int64)
        if bins.size == 0 or bins.min() <= 0:
            raise ValueError("peak-rate bins must be positive numbers of microseconds")
        self._bin_us = bins
        self._bin_start = np.full(bins.size, _NO_BIN, dtype=np.int64)
        self._bin_count = np.zeros(bins.size, dtype=np.int64)
        self._bin_peak = np.zeros(bins.size, dtype=np.int64)
        self._s = StatsSummary()

    def add(self, chunk: RecordingChunk | Events) -> None:
        """Take one chunk (or bare events) into the statistics."""
        if isinstance(chunk, Events):
            chunk = RecordingChunk(chunk)
        s = self._s
        s.chunks += 1
        ev = chunk.events
        n = len(ev)
        if n:
            n_on = int(_accumulate(ev.t, ev.p, self._bin_us, self._bin_start, self._bin_count, self._bin_peak))
            s.events += n
            s.on_events += n_on
            s.off_events += n - n_on
            if s.t_start_us is None:
                s.t_start_us = int(ev.t[0])
            s.t_end_us = int(ev.t[-1])
        if chunk.frames is not None:
            s.frames += len(chunk.frames)
        if chunk.imu is not None:
            s.imu += len(chunk.imu)
        if chunk.triggers is not None:
            s.triggers += len(chunk.triggers)

    def add_all(self, chunks: Iterable[RecordingChunk | Events]) -> "RecordingStats":
        """Take every chunk of a stream; returns self."""
        for c in chunks:
            self.add(c)
        return self

    def summary(self) -> StatsSummary:
        """The statistics so far (the open bins count towards the peak)."""
        s = self._s
        peaks = {}
        for k in range(self._bin_us.size):
            peaks[int(self._bin_us[k])] = int(max(self._bin_peak[k], self._bin_count[k]))
        return StatsSummary(
            events=s.events,
            on_events=s.on_events,
            off_events=s.off_events,
            t_start_us=s.t_start_us,
            t_end_us=s.t_end_us,
            frames=s.frames,
            imu=s.imu,
            triggers=s.triggers,
            peak_events_per_bin=peaks,
            chunks=s.chunks,
        )
