"""The one output format every ``evsort bench`` command shares.

A row says which ``task`` was measured, by which ``implementation`` (``evsort`` or
the peer library's name), over how many ``events``, in how many ``seconds``; the
throughput ``mev_per_s`` (millions of events per second) follows. Rows print as a
table, or with ``--json`` as one JSON list.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, NamedTuple, Sequence


@dataclass
class BenchRow:
    task: str
    implementation: str
    events: int
    seconds: float
    mev_per_s: float = 0.0
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        if not self.mev_per_s and self.seconds > 0:
            self.mev_per_s = self.events / self.seconds / 1e6

    @property
    def ns_per_event(self) -> float:
        return self.seconds * 1e9 / self.events if self.events else float("nan")

    def as_dict(self) -> dict:
        d = asdict(self)
        extra = d.pop("extra")
        d["ns_per_event"] = self.ns_per_event
        d.update(extra)
        return d


class Timing(NamedTuple):
    """Best of several runs: events handled, wall seconds and this process's CPU seconds.

    On a shared machine the wall time includes waiting for a core; the CPU time does not,
    so rows can carry both.
    """

    events: int
    wall: float
    cpu: float


def best_times(fn: Callable[[], int], repeat: int = 3) -> Timing:
    """Run ``fn`` (which returns the number of events it handled) ``repeat`` times; the best wall and CPU times."""
    best_wall = best_cpu = float("inf")
    n = 0
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        n = fn()
        best_cpu = min(best_cpu, time.process_time() - c0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    return Timing(n, best_wall, best_cpu)


def best_of(fn: Callable[[], int], repeat: int = 3) -> tuple[int, float]:
    """``(events, best wall seconds)`` of :func:`best_times`."""
    n, wall, _ = best_times(fn, repeat)
    return n, wall


def emit(rows: Sequence[BenchRow], as_json: bool, title: str = "benchmark") -> None:
    """Print rows as a rich table or as a JSON list."""
    if as_json:
        print(json.dumps([r.as_dict() for r in rows], indent=1))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    extra_keys = sorted({k for r in rows for k in r.extra})
    for col in ("task", "implementation", "events", "seconds", "Mev/s", "ns/event", *extra_keys):
        table.add_column(col, justify="left" if col in ("task", "implementation") else "right")
    for r in rows:
        table.add_row(
            r.task,
            r.implementation,
            f"{r.events:,}",
            f"{r.seconds:.4f}",
            f"{r.mev_per_s:.1f}",
            f"{r.ns_per_event:.2f}",
            *[_fmt(r.extra.get(k, "")) for k in extra_keys],
        )
    import sys

    # piped output keeps every column readable instead of squeezing to 80 columns
    Console(width=None if sys.stdout.isatty() else 200).print(table)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)
