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

from evsort.inspection.events import Events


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


def write_synthetic(path: Path, n_events: int, format: str | None = None, *, width: int = 640, height: int = 480, seed: int = 0, **kw) -> Path:
    """Write a synthetic recording of ``n_events`` with the registered writer for ``format``."""
    from evsort.inspection.io import open_writer

    path = Path(path)
    with open_writer(path, width, height, format) as w:
        for ev in synthetic_chunks(n_events, width, height, seed=seed, **kw):
            w.write(ev)
    return path
