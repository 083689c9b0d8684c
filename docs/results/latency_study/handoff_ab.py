"""The tracker's hand-off sample building, old against new, alternated per run in one process (docs/benchmarks.md,
"The hand-off sample building, faster").

``OLD`` is a copy of an earlier ``plugins/tracking/samples.py`` (e.g. ``git show main:plugins/tracking/samples.py >
/tmp/old_samples.py``); it is loaded as a second module of the tracking package and swapped into the tracker per run.
Prints, per demo scene and version, p50 / p99 of the tracker's call in the hand-off packet, of ``hats_svm``, of the
CPU to the decision (thread CPU time) and of the wall latency.

Run from the repository root: ``python docs/results/latency_study/handoff_ab.py /tmp/old_samples.py [ROUNDS]``.
"""

from __future__ import annotations

import importlib.util
import sys
import time

from evsort.datasets import demo
from evsort.inspection.batch import prepare_pipeline
from evsort.inspection.io import open_recording
from evsort.inspection.runner import Runner
from evsort.plugins.tracking import meanshift, samples


def quantile(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q * (len(v) - 1))))]


def main(old_path: str, rounds: int) -> None:
    spec = importlib.util.spec_from_file_location("evsort.plugins.tracking._old_samples", old_path)
    old = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = old
    spec.loader.exec_module(old)
    versions = {
        "old": (old.build_sample, old.roi_events_from_log),
        "new": (samples.build_sample, samples.roi_events_from_log),
    }
    for scene in demo.names():
        pipe = prepare_pipeline(scene, (), demo.model_path(scene))
        parts: dict[str, list] = {"old": [], "new": []}
        for k in range(rounds + 1):  # round 0 loads kernels and warms caches
            for name in ("old", "new") if k % 2 == 0 else ("new", "old"):
                meanshift.build_sample, meanshift.roi_events_from_log = versions[name]
                runner = Runner(pipe, perf=True, perf_clock=time.thread_time_ns)
                with open_recording(demo.path(scene)) as r:
                    runner.run_all(r)
                if k:
                    parts[name] += runner.stats.latency_parts
        for name, got in parts.items():
            keys = [k for k in got[0] if k not in ("object_id", "processing_latency_us", "gc")]
            rows = {
                "tracker": [p["tracker"] / 1e3 for p in got],
                "hats_svm": [p.get("stage:hats_svm", 0) / 1e3 for p in got],
                "cpu to decision": [sum(p[k] for k in keys) / 1e3 for p in got],
                "wall latency": [p["processing_latency_us"] for p in got],
            }
            text = ", ".join(f"{k} {quantile(v, 0.5):.0f} / {quantile(v, 0.99):.0f} µs" for k, v in rows.items())
            print(f"{scene} {name} ({len(got)} decisions): {text}")
    meanshift.build_sample, meanshift.roi_events_from_log = versions["new"]


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 4)
