"""The stream's clock as the runner sees it: where the stream is, and when each recent packet arrived.

A sorter needs two clocks to state its latencies (ALGORITHMS.md §2, §8): the
stream's own (µs, the packets' time) and the wall clock (when a packet reached
the pipeline). :class:`StreamClock` keeps the end time and arrival time of the
last :data:`RING` packets in a fixed ring, so memory stays bounded however long
the stream runs; the runner ticks it once per packet.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["RING", "StreamClock"]

#: Packets remembered: 65536 packets of 500 µs are 33 s of stream.
RING = 1 << 16


class StreamClock:
    """Stream time and packet arrival times, ticked by the runner.

    Attributes
    ----------
    now_us : int or None
        End of the packet being processed (the stream time up to which data has arrived).
    now_ns : int or None
        Wall-clock arrival (``time.perf_counter_ns``) of that packet.
    """

    __slots__ = ("_n", "_ns", "_t", "now_ns", "now_us")

    def __init__(self):
        self.now_us: int | None = None
        self.now_ns: int | None = None
        self._t = np.zeros(RING, np.int64)
        self._ns = np.zeros(RING, np.int64)
        self._n = 0

    def tick(self, t_end_us: int, arrival_ns: int) -> None:
        """A packet ending at ``t_end_us`` arrived at ``arrival_ns``."""
        k = self._n & (RING - 1)
        self._t[k] = t_end_us
        self._ns[k] = arrival_ns
        self._n += 1
        self.now_us = t_end_us
        self.now_ns = arrival_ns

    def arrival_ns(self, t_us: int) -> int | None:
        """Arrival of the packet that holds stream time ``t_us`` (the first one ending after it).

        None when that packet is older than the ring or has not arrived.
        """
        n = self._n
        if n == 0:
            return None
        lo = max(0, n - RING)
        # the ring holds packets lo..n-1 in time order; binary search over the logical index
        a, b = lo, n
        while a < b:
            m = (a + b) // 2
            if self._t[m & (RING - 1)] > t_us:
                b = m
            else:
                a = m + 1
        if a == n:
            return None
        if a == lo and lo > 0:
            return None
        return int(self._ns[a & (RING - 1)])

    def processing_latency_ns(self, t_us: int, now_ns: int | None = None) -> int | None:
        """Wall time from the arrival of the packet holding ``t_us`` to ``now_ns`` (default: now)."""
        a = self.arrival_ns(t_us)
        if a is None:
            return None
        return (time.perf_counter_ns() if now_ns is None else now_ns) - a
