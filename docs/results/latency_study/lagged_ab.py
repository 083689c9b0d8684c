"""The hand-off packet with the ``smoothed`` against the ``lagged`` placement, alternated per run in one process
(docs/benchmarks.md "Processing latency p99 <= 2 ms: what bounds it", docs/sorting.md "Latency").

Per demo scene and placement, p50 / p99 of each part of the CPU to the decision (the runner's ``latency_parts``,
thread CPU time) and of the wall latency, plus the tracker's whole CPU time per run (the lagged placement moves its
work from the hand-off packet into the packets before it, so the run's total is the cost of that). Both placements
run the same preset and the same bundled model; ``smoothed`` is the preset with ``meanshift.placement=smoothed``.

Run from the repository root: ``python docs/results/latency_study/lagged_ab.py [ROUNDS [OVERRIDE ...]]``; the
overrides (``stage.field=value``) go to the lagged side, e.g. ``meanshift.placement_every_us=2000``.
"""

from __future__ import annotations

import sys
import time

from evsort.datasets import demo
from evsort.inspection.batch import prepare_pipeline
from evsort.inspection.io import open_recording
from evsort.inspection.runner import Runner

PLACEMENTS = {"smoothed": ["meanshift.placement=smoothed"], "lagged": ["meanshift.placement=lagged"]}


def quantile(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q * (len(v) - 1))))]


def one_run(scene: str, placement: str) -> tuple[list[dict], float, list]:
    pipe = prepare_pipeline(scene, PLACEMENTS[placement], demo.model_path(scene))
    runner = Runner(pipe, perf=True, perf_clock=time.thread_time_ns)
    decisions = []
    with open_recording(demo.path(scene)) as r:
        for res in runner.run(r):
            decisions += [(d.object_id, d.label, d.action, d.actuate_at_us) for d in res.decisions]
    m = runner.stats.meter("meanshift")
    return runner.stats.latency_parts, (m.ns / 1e6 if m is not None else float("nan")), decisions


def main(rounds: int) -> None:
    for scene in demo.names():
        parts: dict[str, list] = {p: [] for p in PLACEMENTS}
        tracker_ms: dict[str, list] = {p: [] for p in PLACEMENTS}
        for k in range(rounds + 1):  # round 0 loads kernels and warms caches
            for placement in list(PLACEMENTS) if k % 2 == 0 else list(PLACEMENTS)[::-1]:
                got, ms, decisions = one_run(scene, placement)
                if k:
                    parts[placement] += got
                    tracker_ms[placement].append(ms)
        for placement, rows in parts.items():
            keys = [key for key in rows[0] if key not in ("object_id", "processing_latency_us")]
            line = [f"{scene:9s} {placement:9s} n={len(rows):3d}"]
            for key in keys:
                vals = [r[key] / 1e3 for r in rows]
                line.append(f"{key} {quantile(vals, 0.5):.0f}/{quantile(vals, 0.99):.0f}")
            cpu = [sum(r[key] for key in keys if key != "gc") / 1e3 for r in rows]
            wall = [r["processing_latency_us"] for r in rows if r["processing_latency_us"] is not None]
            line.append(f"CPU to decision {quantile(cpu, 0.5):.0f}/{quantile(cpu, 0.99):.0f} us")
            line.append(f"wall {quantile(wall, 0.5):.0f}/{quantile(wall, 0.99):.0f} us")
            line.append(f"tracker per run {min(tracker_ms[placement]):.1f}-{max(tracker_ms[placement]):.1f} ms CPU")
            print("  ".join(line), flush=True)


if __name__ == "__main__":
    PLACEMENTS["lagged"] += sys.argv[2:]
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 4)
