"""Live input: a DV network event stream (dv-processing's ``NetworkReader``) as a pipeline source.

``tcp://HOST:PORT`` names a DV TCP server — a DV runtime's network output, a
camera service, or :func:`serve_recording` replaying a file — and
:class:`NetworkSource` streams its event batches as
:class:`~evsort.inspection.events.RecordingChunk`\\ s, so a
:class:`~evsort.inspection.runner.Runner` runs over it as over a file. The
stream ends cleanly when the server closes it or when no event arrives for
``stall_s`` seconds (a stalled source); what the pipeline decided until then
stays decided.

Needs ``dv-processing`` (``pip install 'evsort[peers]'``).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from urllib.parse import urlparse

from ..errors import ConfigError
from ..events import Events, RecordingChunk
from .base import StreamInfo

__all__ = ["NetworkSource", "is_network_url", "parse_tcp_url", "serve_recording", "DRAIN_S"]

#: After the reader reports the connection closed, keep polling it this long for batches still queued.
DRAIN_S = 0.25


def is_network_url(text: str) -> bool:
    return str(text).startswith("tcp://")


def parse_tcp_url(url: str) -> tuple[str, int]:
    """``tcp://HOST:PORT`` → (host, port); host defaults to 127.0.0.1."""
    u = urlparse(url)
    if u.scheme != "tcp" or u.port is None:
        raise ConfigError(f"--source {url!r}: expected tcp://HOST:PORT, e.g. tcp://127.0.0.1:7777")
    return u.hostname or "127.0.0.1", int(u.port)


def _dv():
    try:
        import dv_processing as dv
    except ImportError:
        raise ConfigError("live network input needs dv-processing: pip install 'evsort[peers]'") from None
    return dv


class NetworkSource:
    """Events from a DV TCP server, chunk by chunk.

    Parameters
    ----------
    url : str
        ``tcp://HOST:PORT``.
    stall_s : float
        End the stream when no events came for this long.
    connect_s : float
        Keep trying to connect this long (the server may start after us).
    min_chunk_events : int
        Batches are gathered into chunks of at least this many events (or
        whatever arrived within ``max_wait_s``), so the pipeline is not called
        per tiny network packet.
    """

    def __init__(
        self,
        url: str,
        *,
        stall_s: float = 2.0,
        connect_s: float = 10.0,
        min_chunk_events: int = 20_000,
        max_wait_s: float = 0.002,
    ):
        dv = _dv()
        self.url = url
        self.host, self.port = parse_tcp_url(url)
        self.stall_s = float(stall_s)
        self.min_chunk_events = int(min_chunk_events)
        self.max_wait_s = float(max_wait_s)
        #: Batches that came after the reader said the connection was closed (its own thread was still
        #: handing on what it had decoded): a stream that ended at the first such "closed" lost them.
        self.batches_after_close = 0
        #: Why the stream ended: "closed" (the server ended it), "stalled" or "stopped" (:meth:`stop`).
        self.ended_by: str | None = None
        self._stop = False
        deadline = time.monotonic() + connect_s
        err = None
        while True:
            try:
                self._reader = dv.io.NetworkReader(self.host, self.port)
                break
            except RuntimeError as e:  # refused: the server is not up yet
                err = e
                if time.monotonic() >= deadline:
                    raise ConfigError(f"{url}: cannot connect: {err}") from None
                time.sleep(0.05)
        if not self._reader.isEventStreamAvailable():
            raise ConfigError(f"{url}: the server sends no event stream")
        w, h = self._reader.getEventResolution()
        self.info = StreamInfo(url, "dv-network", int(w), int(h), ["events"], {"camera": self._reader.getCameraName()})

    def chunks(self) -> Iterator[RecordingChunk]:
        r = self._reader
        w, h = self.info.width, self.info.height
        last_data = time.monotonic()
        parts: list[Events] = []
        n = 0
        first_at = 0.0
        closed_at = None
        while True:
            if self._stop:
                self.ended_by = "stopped"
                return
            try:
                batch = r.getNextEventBatch()
            except RuntimeError:  # the connection broke: as good as closed
                batch = None
            now = time.monotonic()
            if batch is not None and len(batch):
                if closed_at is not None:
                    self.batches_after_close += 1
                    closed_at = now  # still draining: wait the whole grace again
                if not parts:
                    first_at = now
                parts.append(_from_store(batch, w, h))
                n += len(parts[-1])
                last_data = now
                if n < self.min_chunk_events and now - first_at < self.max_wait_s:
                    continue
            if parts:  # enough gathered, or nothing more right now: hand on what came
                yield RecordingChunk(Events.concatenate(parts, w, h))
                parts, n = [], 0
                continue
            if not r.isRunning():
                # the reader's thread may still queue batches it read before it saw the end: poll on a while
                closed_at = now if closed_at is None else closed_at
                if now - closed_at < DRAIN_S:
                    time.sleep(0.0005)
                    continue
                self.ended_by = "closed"
                return
            if now - last_data >= self.stall_s:
                self.ended_by = "stalled"
                return
            time.sleep(0.0005)

    def stop(self) -> None:
        """End :meth:`chunks` at its next poll (from another thread): what arrived so far is handed on first."""
        self._stop = True

    def close(self) -> None:
        self._reader = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _from_store(store, width: int, height: int) -> Events:
    arr = store.numpy()
    return Events(arr["timestamp"], arr["x"], arr["y"], arr["polarity"].astype("int8") * 2 - 1, width, height)


def serve_recording(
    path,
    port: int,
    host: str = "127.0.0.1",
    *,
    wait_client_s: float = 30.0,
    realtime: bool = False,
    hold_s: float = 0.0,
) -> int:
    """Replay a recording as a DV TCP event stream (for testing a live setup); returns the events sent.

    Waits for one client, sends every chunk (paced by the stream's own clock
    when ``realtime``), waits until the queue drained, keeps the connection open
    without data for ``hold_s`` (a stalled source), and returns. End the process
    right after (``os._exit``): the writer's destructor may wait for its client.
    """
    dv = _dv()
    from . import open_recording

    with open_recording(path) as reader:
        info = reader.info
        stream = dv.io.Stream.EventStream(0, "events", "evsort-replay", (info.width, info.height))
        writer = dv.io.NetworkWriter(host, int(port), stream)
        deadline = time.monotonic() + wait_client_s
        while writer.getClientCount() == 0:
            if time.monotonic() > deadline:
                raise ConfigError(f"tcp://{host}:{port}: no client connected within {wait_client_s} s")
            time.sleep(0.01)
        sent = 0
        t0_wall = time.monotonic()
        t0_stream = None
        for chunk in reader.chunks():
            ev = chunk.events
            for a in range(0, len(ev), 10_000):
                part = ev[a : a + 10_000]
                if realtime and len(part):
                    t0_stream = int(part.t[0]) if t0_stream is None else t0_stream
                    lag = (int(part.t[0]) - t0_stream) / 1e6 - (time.monotonic() - t0_wall)
                    if lag > 0:
                        time.sleep(lag)
                while writer.getQueuedPacketCount() > 64:
                    time.sleep(0.001)
                writer.writeEvents(part.to_dv())
                sent += len(part)
        while writer.getQueuedPacketCount():
            time.sleep(0.01)
        time.sleep(hold_s)
        return sent
