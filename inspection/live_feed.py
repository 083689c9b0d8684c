"""A live stream read in its own thread, so that its consumer is never held up waiting for the network.

:class:`~evsort.inspection.io.network.NetworkSource` polls its server and
blocks until events come. A viewer's processing thread must stay free to take
commands, so :class:`LiveFeed` reads the source in a background thread into a
queue; the consumer processes only what has arrived (:meth:`LiveFeed.pending`)
and can tell how far behind the stream it is (:meth:`LiveFeed.stream_time_received`).
Every event is kept: a sorter must see all of them, so a consumer that cannot
keep up falls behind (and says so) rather than skipping events.
"""

from __future__ import annotations

import queue
import threading
from typing import Iterator

from .events import RecordingChunk

__all__ = ["LiveFeed"]

_END = object()


class LiveFeed:
    """Chunks of a live source, read ahead by a background thread.

    Parameters
    ----------
    source
        A stream with ``info``, ``chunks()`` and optionally ``stop()``, ``close()`` and
        ``ended_by`` (a :class:`~evsort.inspection.io.network.NetworkSource`).
    poll_s : float
        How often a waiting :meth:`chunks` looks whether the feed was stopped.
    """

    #: Playback treats a stream with this flag as live: opened once, never re-read.
    live = True

    def __init__(self, source, *, poll_s: float = 0.05):
        self.source = source
        self.info = source.info
        self.poll_s = float(poll_s)
        self._queue: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._received_events = 0
        self._t_received: int | None = None
        self._stopped = False
        self._consumed = False
        #: Why reading ended: the source's ``ended_by`` ("closed", "stalled", "stopped") or ``"error: ..."``.
        self.ended_by: str | None = None
        self._thread = threading.Thread(target=self._read, name="evsort-live-feed", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            for chunk in self.source.chunks():
                ev = chunk.events
                if len(ev):
                    with self._lock:
                        self._received_events += len(ev)
                        self._t_received = int(ev.t[-1])
                self._queue.put(chunk)
                if self._stopped:
                    break
            self.ended_by = getattr(self.source, "ended_by", None) or ("stopped" if self._stopped else "closed")
        except Exception as e:  # noqa: BLE001 - a broken connection ends the feed; the consumer reports why
            self.ended_by = f"error: {type(e).__name__}: {e}"
        finally:
            self._queue.put(_END)

    # the consumer's side -----------------------------------------------------------------
    def pending(self) -> int:
        """Chunks arrived and not taken yet (plus the end mark, once the source ended)."""
        return self._queue.qsize()

    @property
    def ended(self) -> bool:
        """Whether the source has ended (chunks may still wait in the queue)."""
        return self.ended_by is not None

    def stream_time_received(self) -> int | None:
        """Time of the latest event that arrived (µs, stream time), or None before the first."""
        with self._lock:
            return self._t_received

    @property
    def received_events(self) -> int:
        with self._lock:
            return self._received_events

    def chunks(self) -> Iterator[RecordingChunk]:
        """The chunks as they arrive, once (a live stream cannot be read again); ends with the source."""
        if self._consumed:
            raise RuntimeError("a live feed is read once")
        self._consumed = True
        while True:
            try:
                item = self._queue.get(timeout=self.poll_s)
            except queue.Empty:
                if self._stopped and not self._thread.is_alive():
                    return
                continue
            if item is _END:
                return
            yield item

    def stop(self) -> None:
        """Ask the source to end (from any thread); :meth:`chunks` then ends after what had arrived."""
        self._stopped = True
        stop = getattr(self.source, "stop", None)
        if stop is not None:
            stop()

    def close(self) -> None:
        """Stop reading and release the source."""
        self.stop()
        self._thread.join(timeout=5.0)
        close = getattr(self.source, "close", None)
        if close is not None and not self._thread.is_alive():
            close()
