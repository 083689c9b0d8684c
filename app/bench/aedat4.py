"""Reading speed of the AEDAT4 reader next to dv-processing's ``MonoCameraRecording``.

Both sides open the file and stream every event, and only the events (dv's
``getNextEventBatch`` touches no other stream's packets; evsort is asked for
``streams=("events",)``). evsort's figure includes splitting the events into
columns and the event-model checks every reader applies (time order, pixel range).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from .rows import BenchRow

TASK = "read aedat4"


def _read_evsort(path: Path, streams=("events",)) -> int:
    from evsort.inspection.io.aedat4.reader import Aedat4Reader

    with Aedat4Reader(path, streams=streams) as r:
        return sum(len(e) for e in r.events())


def _read_dv(path: Path) -> int:
    import dv_processing as dv

    rec = dv.io.MonoCameraRecording(str(path))
    n = 0
    while True:
        batch = rec.getNextEventBatch()
        if batch is None:
            return n
        n += batch.size()


def _once(fn) -> tuple[int, float]:
    t0 = time.perf_counter()
    n = fn()
    return n, time.perf_counter() - t0


def bench_aedat4(path, repeat: int = 5) -> list[BenchRow]:
    """Best time to read all events of ``path`` with evsort and (when installed) dv-processing.

    The two alternate run by run, so that a change in the machine's load hits
    both; short files get more runs (at least ``repeat``, up to 50, about 0.2 s each side).
    Returns rows with task ``"read aedat4"`` and implementations ``"evsort"`` and ``"dv-processing"``.
    """
    path = Path(path)
    impls = {"evsort": lambda: _read_evsort(path)}
    try:
        import dv_processing  # noqa: F401

        impls["dv-processing"] = lambda: _read_dv(path)
    except ImportError:
        pass
    for fn in impls.values():  # warm up: numba kernels, page cache
        fn()
    best = {name: _once(fn) for name, fn in impls.items()}
    runs = max(repeat, min(50, math.ceil(0.2 / max(best["evsort"][1], 1e-6))))
    for _ in range(runs):
        for name, fn in impls.items():
            n, s = _once(fn)
            if s < best[name][1]:
                best[name] = (n, s)
    return [BenchRow(TASK, name, n, s, extra={"file": path.name, "runs": runs}) for name, (n, s) in best.items()]
