"""Event-column buffers that readers reuse once nobody holds them any more.

A reader fills fresh columns for every chunk, 13 bytes per event. Fresh memory
costs a page fault on first touch — ~1.2 µs per 4 KiB page on the virtual
machines we measure on, ~3.8 ns per event, as much as decoding the events —
and the C allocator hands big blocks back to the system when they are freed,
so every chunk pays it again. The pool keeps a few column sets and hands one
out again when the only references left are its own: a chunk's ``Events`` hold
views of the pooled arrays, and every view (or anything else built on the
array: a memoryview, a torch tensor) holds a reference to it, so while any of
them is alive the set is not reused. Nothing is copied and nothing is shared
that someone still uses.
"""

from __future__ import annotations

import sys
import threading

import numpy as np

#: column sets kept at most, and their total size
MAX_SETS = 4
MAX_BYTES = 96 << 20
_BYTES_PER_EVENT = 8 + 2 + 2 + 1


class _ColumnSet:
    __slots__ = ("arrays", "capacity")

    def __init__(self, n: int):
        self.arrays = (np.empty(n, np.int64), np.empty(n, np.uint16), np.empty(n, np.uint16), np.empty(n, np.int8))
        self.capacity = n


def _refs_when_free() -> int:
    # references to a pooled array that nobody else holds, seen from _is_free
    probe = _ColumnSet(1)
    return max(sys.getrefcount(a) for a in probe.arrays)


class ColumnPool:
    """A thread-safe pool of ``(t, x, y, p)`` column buffers."""

    def __init__(self, max_sets: int = MAX_SETS, max_bytes: int = MAX_BYTES):
        self.max_sets = max_sets
        self.max_bytes = max_bytes
        self._sets: list[_ColumnSet] = []
        self._lock = threading.Lock()

    @staticmethod
    def _is_free(s: _ColumnSet) -> bool:
        return max(sys.getrefcount(a) for a in s.arrays) <= _FREE

    def columns(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Columns for ``n`` events (int64 t, uint16 x, uint16 y, int8 p; contents undefined)."""
        with self._lock:
            best = None
            for s in self._sets:
                if s.capacity >= n and (best is None or s.capacity < best.capacity) and self._is_free(s):
                    best = s
            if best is None:
                best = _ColumnSet(n)
                if n * _BYTES_PER_EVENT <= self.max_bytes:
                    self._keep(best)
            return tuple(a[:n] for a in best.arrays)

    def _keep(self, new: _ColumnSet) -> None:
        # make room by dropping free sets, smallest first; sets still in use are only forgotten
        self._sets.sort(key=lambda s: (not self._is_free(s), s.capacity))
        while self._sets and (
            len(self._sets) >= self.max_sets
            or sum(s.capacity for s in self._sets) + new.capacity > self.max_bytes // _BYTES_PER_EVENT
        ):
            self._sets.pop(0)
        self._sets.append(new)

    def clear(self) -> None:
        """Forget every kept set (their memory goes once nobody uses it)."""
        with self._lock:
            self._sets.clear()


_FREE = _refs_when_free()

#: the pool every reader shares
POOL = ColumnPool()
