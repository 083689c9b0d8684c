"""Benchmarks of the Prophesee RAW readers against faery and expelliarmus.

:func:`bench_prophesee` times reading whole EVT 2.0 / EVT 3.0 files with
evsort, faery and expelliarmus in the same run (best of a few repeats, after
a warm-up so numba compilation is not timed; implementations take turns so
they share the machine's background load). The real sample files are short
(≤ 0.5 M events), so it also writes synthetic long files with
:func:`write_raw` and times those.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from evsort.inspection.events import Events
from evsort.inspection.io.raw_writer import write_raw

from .rows import BenchRow, best_of

#: events per synthetic long file
SYNTHETIC_EVENTS = 5_000_000


def synthetic_events(n: int, width: int = 1280, height: int = 720, seed: int = 0, rate_mev_s: float = 5.0):
    """Events shaped like a real CD stream: bursts along rows, shared timestamps, mixed polarity.

    Returns ``(t, x, y, p)``; t is non-decreasing µs at about ``rate_mev_s`` M events/s.
    """
    rng = np.random.default_rng(seed)
    mean_run = 4.0
    groups = int(n / (mean_run * 0.75 * 0.9)) + 16
    run = rng.integers(1, 8, groups)
    gt = np.cumsum(rng.poisson(mean_run / rate_mev_s, groups)).astype(np.int64)
    gy = rng.integers(0, height, groups)
    gx = rng.integers(0, width - 8, groups)
    gp = rng.choice(np.array([-1, 1], np.int8), groups)
    idx = np.repeat(np.arange(groups), run)
    off = np.arange(idx.size) - np.repeat(np.cumsum(run) - run, run)
    keep = rng.random(idx.size) < 0.75
    idx, off = idx[keep][:n], off[keep][:n]
    return gt[idx], (gx[idx] + off).astype(np.uint16), gy[idx].astype(np.uint16), gp[idx]


# benchmark -----------------------------------------------------------------------
def _evsort_reader(path: Path, encoding: str) -> Callable[[], int]:
    from evsort.inspection.io import open_recording

    def run() -> int:
        n = 0
        # The format is named, as the peers are told they read EVT files.
        with open_recording(path, format=encoding) as r:
            for c in r.chunks():
                n += len(c.events)
        return n

    return run


def _faery_reader(path: Path) -> Callable[[], int] | None:
    try:
        from faery.extension import evt
    except ImportError:
        return None

    def run() -> int:
        n = 0
        with evt.Decoder(str(path), (1280, 720), None) as d:
            for packet in d:
                n += len(packet["events"])
        return n

    return run


def _expelliarmus_reader(path: Path, encoding: str) -> Callable[[], int] | None:
    try:
        import expelliarmus
    except ImportError:
        return None

    def run() -> int:
        return len(expelliarmus.Wizard(encoding=encoding).read(str(path)))

    return run


def _bench_file(path: Path, encoding: str, label: str, repeat: int) -> list[BenchRow]:
    impls = [
        (name, fn)
        for name, fn in (
            ("evsort", _evsort_reader(path, encoding)),
            ("faery", _faery_reader(path)),
            ("expelliarmus", _expelliarmus_reader(path, encoding)),
        )
        if fn is not None
    ]
    slowest = 0.0
    for _, fn in impls:
        _, sec = best_of(fn, 1)  # warm-up: numba compilation, page cache
        slowest = max(slowest, sec)
    # Round-robin repeats, best of each: on a shared machine every implementation
    # then sees the same background load. Short files get more rounds (up to
    # about a quarter second per implementation) so one quiet moment is caught.
    rounds = max(repeat, min(50, int(0.25 / max(slowest, 1e-4))))
    best = {name: (0, float("inf")) for name, _ in impls}
    for _ in range(rounds):
        for name, fn in impls:
            n, sec = best_of(fn, 1)
            if sec < best[name][1]:
                best[name] = (n, sec)
    return [BenchRow(f"read {encoding}", name, n, sec, extra={"file": label}) for name, (n, sec) in best.items()]


def bench_prophesee(
    paths: Sequence[os.PathLike | str] = (), *, synthetic_events_n: int = SYNTHETIC_EVENTS, repeat: int = 5
) -> list[BenchRow]:
    """Time evsort, faery and expelliarmus reading EVT 2.0 / EVT 3.0 files.

    Parameters
    ----------
    paths : sequence of path-like
        RAW files to time (other formats are skipped).
    synthetic_events_n : int
        Events in each synthetic long file (one EVT 2.0, one EVT 3.0); 0 skips them.
    repeat : int
        Timed rounds; each round runs every implementation once, and each
        implementation's best round is kept.

    Returns
    -------
    list of BenchRow
        One row per file and implementation; ``extra["file"]`` names the file.
    """
    from evsort.inspection.io import detect_format

    rows: list[BenchRow] = []
    for p in map(Path, paths):
        fmt = detect_format(p)
        if fmt in ("evt2", "evt3"):
            rows += _bench_file(p, fmt, p.name, repeat)
    if synthetic_events_n > 0:
        t, x, y, pol = synthetic_events(synthetic_events_n)
        with tempfile.TemporaryDirectory(prefix="evsort-bench-") as tmp:
            for enc in ("evt2", "evt3"):
                f = Path(tmp) / f"synthetic_{enc}.raw"
                write_raw(f, enc, Events(t, x, y, pol, 1280, 720))
                rows += _bench_file(f, enc, f"synthetic {synthetic_events_n / 1e6:g}M events", repeat)
                f.unlink()
    return rows
