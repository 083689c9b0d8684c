"""Reading speed of the AEDAT4 reader next to dv-processing's ``MonoCameraRecording``.

Both sides open the file and stream every event; evsort's figure includes the
event-model checks every reader applies (time order, pixel range).
"""

from __future__ import annotations

from pathlib import Path

from evsort.inspection.bench import BenchRow, best_of

TASK = "read aedat4"


def _read_evsort(path: Path) -> int:
    from evsort.inspection.io.aedat4.reader import Aedat4Reader

    with Aedat4Reader(path) as r:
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


def bench_aedat4(path, repeat: int = 5) -> list[BenchRow]:
    """Best-of-``repeat`` time to read all events of ``path`` with evsort and (when installed) dv-processing.

    Returns rows with task ``"read aedat4"`` and implementations ``"evsort"`` and ``"dv-processing"``.
    """
    path = Path(path)
    _read_evsort(path)  # compile/load the numba kernels outside the timing
    rows = []
    n, s = best_of(lambda: _read_evsort(path), repeat)
    rows.append(BenchRow(TASK, "evsort", n, s, extra={"file": path.name}))
    try:
        import dv_processing  # noqa: F401
    except ImportError:
        return rows
    n, s = best_of(lambda: _read_dv(path), repeat)
    rows.append(BenchRow(TASK, "dv-processing", n, s, extra={"file": path.name}))
    return rows
