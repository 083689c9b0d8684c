"""The ``hats_svm`` stage in the hand-off packet: the general path against the one-object path, alternated per run
in one process (docs/classifiers.md § Speed, docs/benchmarks.md "Processing latency p99 <= 2 ms: what bounds it").

Per demo scene and path, p50 / p99 of the ``hats_svm`` stage's thread CPU time in the pipeline (the runner's
``latency_parts``), of the CPU to the decision and of the wall latency; then the same stage call hot (every sample
of the run decided again 10 times in a row), and the kernels alone on those samples (CBW contrast curve, HATS).

Run from the repository root: ``python docs/results/latency_study/hats_svm_ab.py [ROUNDS]``.
"""

from __future__ import annotations

import sys
import time

from evsort.datasets import demo
from evsort.inspection.batch import prepare_pipeline
from evsort.inspection.io import open_recording
from evsort.inspection.models import load_model
from evsort.inspection.runner import Runner
from evsort.plugins.classifiers import _hats_svm
from evsort.plugins.classifiers.stages import ModelClassifierStage

FOR_SPEC = _hats_svm.HatsSvmPath.for_spec
PATHS = {"general": classmethod(lambda cls, *args: None), "one-object": FOR_SPEC}


def quantile(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q * (len(v) - 1))))]


def pipeline_round(scene: str, path: str, samples: list) -> list[dict]:
    _hats_svm.HatsSvmPath.for_spec = PATHS[path]
    pipe = prepare_pipeline(scene, (), demo.model_path(scene))
    runner = Runner(pipe, perf=True, perf_clock=time.thread_time_ns)
    process = ModelClassifierStage.process

    def keep(stage, sample):
        samples.append(sample)
        return process(stage, sample)

    ModelClassifierStage.process = keep
    try:
        with open_recording(demo.path(scene)) as r:
            runner.run_all(r)
    finally:
        ModelClassifierStage.process = process
        _hats_svm.HatsSvmPath.for_spec = FOR_SPEC
    return runner.stats.latency_parts


def hot_round(scene: str, samples: list, repeats: int = 10) -> dict[str, list[float]]:
    """Thread CPU µs per call, hot: the stage's decision on either path, and the one-object path's parts."""
    clf = load_model(demo.model_path(scene))
    fast = clf.one_object
    calls = {
        "general": lambda s: clf.decide(s),
        "one-object": lambda s: clf.decide(s),
        "one-object margins": fast.sample_margins,
        "one-object CBW window": fast._window,
    }
    got: dict[str, list[float]] = {name: [] for name in calls}
    for k in range(repeats):
        for path in list(calls) if k % 2 == 0 else list(calls)[::-1]:
            clf.one_object = None if path == "general" else fast
            for s in samples:
                t0 = time.thread_time_ns()
                calls[path](s)
                got[path].append((time.thread_time_ns() - t0) / 1e3)
    clf.one_object = fast
    return got


def main(rounds: int) -> None:
    for scene in demo.names():
        parts: dict[str, list] = {"general": [], "one-object": []}
        samples: list = []
        for k in range(rounds + 1):  # round 0 loads kernels and warms caches
            for path in ("general", "one-object") if k % 2 == 0 else ("one-object", "general"):
                got = pipeline_round(scene, path, samples if k == 0 and path == "general" else [])
                if k:
                    parts[path] += got
        for path, got in parts.items():
            keys = [k for k in got[0] if k not in ("object_id", "processing_latency_us", "gc")]
            rows = {
                "hats_svm": [p.get("stage:hats_svm", 0) / 1e3 for p in got],
                "cpu to decision": [sum(p[k] for k in keys) / 1e3 for p in got],
                "wall latency": [p["processing_latency_us"] for p in got],
            }
            text = ", ".join(f"{k} {quantile(v, 0.5):.0f} / {quantile(v, 0.99):.0f} µs" for k, v in rows.items())
            print(f"{scene} pipeline {path} ({len(got)} decisions): {text}")
        per_object = {path: {} for path in parts}
        for path, got in parts.items():
            for p in got:
                per_object[path].setdefault(p["object_id"], []).append(p.get("stage:hats_svm", 0))
        ratios = [
            quantile(per_object["one-object"][i], 0.5) / quantile(per_object["general"][i], 0.5)
            for i in per_object["general"]
            if i in per_object["one-object"]
        ]
        print(f"{scene} pipeline hats_svm one-object / general, per object (median of rounds): "
              + " ".join(f"{r:.2f}" for r in ratios))
        for path, v in hot_round(scene, samples).items():
            print(f"{scene} hot {path} ({len(v)} calls): {quantile(v, 0.5):.0f} / {quantile(v, 0.99):.0f} µs")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 4)
