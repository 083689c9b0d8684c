"""``evsort bench runner``: what the pipeline machinery itself costs per packet.

With 500 µs packets a second of recording is 2000 packets, so at filter speeds
of hundreds of millions of events per second the Python work per packet and per
stage matters. The rows time the runner over ready packets with stages that do
nothing (plain, with counts, with ``--perf`` timing), the bare loop over the
same packets as the floor, and the packet cutting from reader-sized chunks.
"""

from __future__ import annotations

import numpy as np

from evsort.inspection.events import Events, RecordingChunk
from evsort.inspection.packets import packetize
from evsort.inspection.stages import FilterStage

from .rows import BenchRow, best_of

__all__ = ["NoOp", "runner_rows"]


class NoOp(FilterStage):
    """Returns its packet unchanged: the cost of a stage call and nothing else."""

    name = "noop"
    summary = "Does nothing (benchmarks)."

    def process(self, packet):
        return packet


def _stream(packets: int, events_per_packet: int, span_us: int) -> Events:
    n = packets * events_per_packet
    rng = np.random.default_rng(0)
    t = np.sort(rng.integers(0, packets * span_us, n)).astype(np.int64)
    return Events(
        t, rng.integers(0, 346, n), rng.integers(0, 260, n), rng.choice(np.array([-1, 1], np.int8), n), 346, 260
    )


def runner_rows(packets: int = 20_000, events_per_packet: int = 50, span_us: int = 500,
                stage_counts=(0, 1, 3, 6), repeat: int = 5) -> list[BenchRow]:
    """Rows: packet cutting, the bare loop, and the runner with 0..N no-op stages in each metering mode."""
    from evsort.inspection.pipeline import Pipeline
    from evsort.inspection.runner import Runner

    ev = _stream(packets, events_per_packet, span_us)
    chunk = 1 << 20
    chunks = [RecordingChunk(ev[i : i + chunk]) for i in range(0, len(ev), chunk)]
    ready = list(packetize(chunks, span_us=span_us))
    n_pk = len(ready)
    rows = []

    def row(task, seconds, **extra):
        extra = {"packets": n_pk, "ns_per_packet": seconds * 1e9 / n_pk, **extra}
        rows.append(BenchRow(task, "evsort", len(ev), seconds, extra=extra))

    _, s = best_of(lambda: sum(len(p) for p in packetize(chunks, span_us=span_us)), repeat)
    row(f"packetize {span_us} us from {chunk:,}-event chunks", s)

    def bare():
        for _ in ready:
            pass
        return len(ev)

    _, s = best_of(bare, repeat)
    row("bare loop over the packets (floor)", s)
    for k in stage_counts:
        pipe = Pipeline()
        for i in range(k):
            pipe.append(NoOp(), id=f"noop{i}")
        for mode, kw in (("plain", {}), ("counts", {"counts": True}), ("perf", {"perf": True})):
            runner = Runner(pipe, **kw)

            def go():
                for _ in runner.run(ready):
                    pass
                return len(ev)

            _, s = best_of(go, repeat)
            row(f"runner, {k} no-op filters, {mode}", s, stages=k)
    return rows
