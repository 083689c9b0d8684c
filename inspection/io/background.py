"""Writing in a thread of its own, so that encoding and compressing overlap the reading.

:class:`BackgroundWriter` wraps any :class:`~evsort.inspection.io.base.Writer`:
``write`` hands the chunk to a worker thread and returns, the worker calls the
wrapped writer's ``write`` in order. It pays where the wrapped writer spends its
time outside the GIL — AEDAT4's LZ4/Zstandard compression, numba's nogil
packing, the file writes — which is most of a writer's time; what it does in
Python still takes turns with the caller.

Memory stays bounded: at most ``depth`` chunks wait, a further ``write`` blocks
until one is taken. The caller must not change a chunk's columns after handing
it over (``evsort filter`` hands over freshly concatenated chunks).

A failure of the wrapped writer (a full disk, an event outside the sensor) is
raised by every later ``write``, or by ``close`` when no ``write`` raised it;
chunks handed over after the failed one are dropped. ``close`` waits for the queue to drain, then closes the wrapped
writer in the calling thread — also after a failure, so the file is left
readable with everything written before it.
"""

from __future__ import annotations

import queue
import threading

from ..events import Events, RecordingChunk
from .base import Writer

__all__ = ["BackgroundWriter"]

_STOP = object()


class BackgroundWriter:
    """A writer whose ``write`` runs the wrapped writer's ``write`` in a worker thread.

    Parameters
    ----------
    writer : Writer
        The writer that does the work; closed by :meth:`close`.
    depth : int
        Chunks that may wait for the worker (a further ``write`` blocks).

    Notes
    -----
    Attributes other than ``write``, ``close`` and the context protocol (``path``,
    ``streams``, ``width``, ...) are the wrapped writer's.
    """

    def __init__(self, writer: Writer, *, depth: int = 2):
        if depth < 1:
            raise ValueError("depth must be at least 1")
        self.writer = writer
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None  # the first failure; the worker drops what follows
        self._reported = False
        self._closed = False
        #: events of the chunks the wrapped writer has taken so far (a failed chunk not counted)
        self.events_written = 0
        self._thread = threading.Thread(target=self._work, name=f"evsort-writer-{writer.format}", daemon=True)
        self._thread.start()

    def __getattr__(self, name):
        # only called for names this class does not define
        return getattr(self.writer, name)

    def _work(self) -> None:
        while True:
            chunk = self._queue.get()
            if chunk is _STOP:
                return
            if self._error is not None:
                continue  # drop what came after a failure; close() reports it
            try:
                self.writer.write(chunk)
                self.events_written += len(chunk.events) if isinstance(chunk, RecordingChunk) else len(chunk)
            except BaseException as e:  # noqa: BLE001 - handed to the caller's thread, raised there
                self._error = e

    def _raise_error(self) -> None:
        if self._error is not None:
            self._reported = True
            raise self._error

    def write(self, chunk: RecordingChunk | Events) -> None:
        """Hand ``chunk`` to the worker; raises a failure of an earlier chunk."""
        if self._closed:
            raise ValueError("write to a closed writer")
        self._raise_error()
        self._queue.put(chunk)

    def close(self) -> None:
        """Write what waits, close the wrapped writer, then raise a failure the worker met; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(_STOP)
        self._thread.join()
        try:
            self.writer.close()
        finally:
            if not self._reported:
                self._raise_error()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
