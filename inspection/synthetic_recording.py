"""Synthetic event streams of any length, made chunk by chunk.

The benchmarks and the bounded-memory tests need long recordings in every
writable format without keeping them in memory: :func:`synthetic_chunks` yields
:class:`~evsort.inspection.events.Events` of a Poisson-like stream (uniform
pixels, random polarity, exponential gaps at a given mean rate), and
:func:`write_synthetic` streams them through any registered writer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from .events import Events


def synthetic_chunks(
    n_events: int,
    width: int = 640,
    height: int = 480,
    *,
    rate_hz: float = 5e6,
    chunk_events: int = 500_000,
    seed: int = 0,
    t0_us: int = 0,
) -> Iterator[Events]:
    """Yield ``n_events`` time-sorted events in chunks of ``chunk_events``.

    Parameters
    ----------
    n_events : int
        Total number of events.
    width, height : int
        Sensor size; pixels are uniform over it.
    rate_hz : float
        Mean event rate; gaps between events are exponential with mean ``1/rate_hz``.
    chunk_events : int
        Events per yielded chunk (memory stays at one chunk).
    seed : int
        Seed of the random generator: the same arguments give the same stream.
    t0_us : int
        Time of the stream's start in µs.
    """
    rng = np.random.default_rng(seed)
    t_float = float(t0_us)
    left = int(n_events)
    mean_gap = 1e6 / float(rate_hz)
    while left > 0:
        k = min(left, int(chunk_events))
        gaps = rng.exponential(mean_gap, k)
        times = t_float + np.cumsum(gaps)
        t_float = float(times[-1])
        t = np.floor(times).astype(np.int64)
        x = rng.integers(0, width, k, dtype=np.uint16)
        y = rng.integers(0, height, k, dtype=np.uint16)
        p = np.where(rng.random(k) < 0.5, np.int8(-1), np.int8(1)).astype(np.int8)
        yield Events(t, x, y, p, width, height)
        left -= k


def write_synthetic(
    path: Path, n_events: int, format: str | None = None, *, width: int = 640, height: int = 480, seed: int = 0, **kw
) -> Path:
    """Write a synthetic recording of ``n_events`` with the registered writer for ``format``."""
    from .io import open_writer

    path = Path(path)
    with open_writer(path, width, height, format) as w:
        for ev in synthetic_chunks(n_events, width, height, seed=seed, **kw):
            w.write(ev)
    return path


def write_synthetic_raw(
    path: Path, n_events: int, encoding: str, *, width: int = 640, height: int = 480, seed: int = 0, **kw
) -> Path:
    """Write a synthetic Prophesee RAW (``encoding`` ``"evt2"`` or ``"evt3"``) chunk by chunk.

    Uses the spec encoders of :mod:`evsort.inspection.io.raw_writer`; the
    encoder state carries over between chunks, so the file is one continuous stream.
    """
    from .io.evt2 import encode_evt2
    from .io.evt3 import encode_evt3
    from .io.raw_writer import raw_header

    enc, word = {"evt2": (encode_evt2, np.dtype("<u4")), "evt3": (encode_evt3, np.dtype("<u2"))}[encoding]
    no_trig = np.empty(0, np.int64)
    state = np.array([-1, 0, -1], np.int64)
    path = Path(path)
    prev = None
    with open(path, "wb") as f:
        f.write(raw_header(encoding, width, height))
        for ev in synthetic_chunks(n_events, width, height, seed=seed, **kw):
            first = int(ev.t[0]) if prev is None else prev
            span = max(0, int(ev.t[-1]) - first)
            out = np.empty(6 * len(ev) + (span >> 12) // 2047 + 64, np.int64)
            k = enc(ev.t, ev.x, ev.y, ev.p, no_trig, no_trig, state, out)
            f.write(out[:k].astype(word).tobytes())
            prev = int(ev.t[-1])
    return path


def readable_writers() -> dict[str, str]:
    """Writers whose files a registered reader claims (by extension): writer name → extension.

    A writer's name need not be its reader's (the ``npz`` writer's files are read
    by the ``numpy`` reader); open such files with format detection.
    """
    from .io import READERS, WRITERS

    claimed = {e for r in READERS.values() for e in r.extensions}
    return {f: w.extensions[0] for f, w in sorted(WRITERS.items()) if w.extensions and w.extensions[0] in claimed}


def producible_formats() -> dict[str, str]:
    """Formats a synthetic recording can be written in (and read back): name → file extension."""
    from .io import READERS

    out = dict(readable_writers())
    for enc in ("evt2", "evt3"):
        if enc in READERS and enc not in out:
            out[enc] = ".raw"
    return out


def write_synthetic_any(path: Path, n_events: int, format: str, **kw) -> Path:
    """Write a synthetic recording in ``format``: its writer, or the RAW encoder for EVT 2.0/3.0."""
    from .io import WRITERS

    if format in WRITERS:
        return write_synthetic(path, n_events, format, **kw)
    if format in ("evt2", "evt3"):
        return write_synthetic_raw(path, n_events, format, **kw)
    raise ValueError(f"no way to synthesise {format!r} recordings")
