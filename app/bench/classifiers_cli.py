"""``evsort bench classifiers``: per-object inference time on one core, window + representation + classifier.

Each method runs with the input it is trained on (HATS + SVM after CBW, ResNet-18 on HATS after CBW,
MatrixLSTM over the whole stream, ...). The weights are the initial ones unless ``--models`` gives trained
model files: inference costs the same either way. Objects are classified one at a time (what a sorter needs),
and the time of the window + representation alone is measured beside the total.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from evsort.inspection.errors import ConfigError

#: methods timed and the targets of issue 14 (ms per object, one core)
TARGETS_MS = {
    "hats_svm": 0.2,
    "resnet18": 5.0,
    "matrixlstm": 10.0,
    "snn_spa": None,
    "snn_surrogate": None,
    "cnn_recency": None,
}


def _samples(dataset: Path | None, scene: str, objects: int, seed: int) -> list:
    if dataset is not None:
        from evsort.datasets.objects_h5 import ObjectDataset

        ds = ObjectDataset(dataset)
        return list(ds.subset(np.arange(min(objects, len(ds)))))
    from evsort.datasets.cropping import crop_recording
    from evsort.datasets.make import SCENES
    from evsort.datasets.synthetic import simulate

    spec = SCENES[scene]
    rec = simulate(
        scene=spec.simulator_scene, objects=objects, seed=seed, width=spec.sensor_size[0], height=spec.sensor_size[1]
    )
    return list(crop_recording(rec, spec.roi_size, span="fully_visible"))[:objects]


def _best_of(fn, samples, repeat: int) -> tuple[float, float]:
    """Median over objects of the best of ``repeat`` runs per object, seconds: (wall, this process's CPU).

    On a shared machine the wall time also counts the waits for a core; the CPU time does not.
    """
    walls, cpus = [], []
    for s in samples:
        wall = cpu = float("inf")
        for _ in range(repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            fn(s)
            wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
        walls.append(wall)
        cpus.append(cpu)
    return float(np.median(walls)), float(np.median(cpus))


def bench_classifiers(samples: list, methods: list[str], models: dict[str, Path], repeat: int = 3) -> list[dict]:
    """One row per method: ms per object in total and for window + representation alone."""
    import torch

    from evsort.inspection.models import load_model
    from evsort.plugins.classifiers import inputs
    from evsort.plugins.classifiers.methods import MatrixLstmClassifier, RecencyClassifier, untrained_classifier

    torch.set_num_threads(1)
    if not samples:
        raise ConfigError("no objects to time")
    roi = samples[0].roi_size
    rows = []
    for m in methods:
        clf = load_model(models[m]) if m in models else untrained_classifier(m, roi, ["a", "b", "c", "d"])
        spec = clf.input_spec
        if isinstance(clf, MatrixLstmClassifier):

            def prep(s, spec=spec):
                inputs.window_events(s, spec["window"])
        elif isinstance(clf, RecencyClassifier):

            def prep(s, clf=clf):
                clf.frames_of([s])
        else:

            def prep(s, spec=spec):
                inputs.make_inputs([s], spec)

        clf.predict_scores(samples[:1])  # warm-up: numba compilation, torch's first-call set-up
        total = _best_of(lambda s, c=clf: c.predict_scores([s]), samples, repeat)
        rep = _best_of(prep, samples, repeat)
        target = TARGETS_MS.get(m)
        rows.append(
            {
                "method": m,
                "representation": spec.get("representation"),
                "window": spec["window"]["kind"],
                "roi": roi,
                "objects": len(samples),
                "ms_per_object": 1e3 * total[0],
                "cpu_ms_per_object": 1e3 * total[1],
                "window_and_representation_ms": 1e3 * rep[0],
                "window_and_representation_cpu_ms": 1e3 * rep[1],
                "target_ms": target,
                "trained": m in models,
            }
        )
    return rows


def register(app: typer.Typer) -> None:
    from ..cli.main import bench_app

    @bench_app.command("classifiers")
    def bench_classifiers_cmd(
        dataset: Optional[Path] = typer.Option(None, "--dataset", help="Objects to classify (default: simulated)."),
        scene: str = typer.Option("balls", "--scene", help="balls or beans, when no --dataset is given."),
        objects: int = typer.Option(10, "--objects", "-n", min=1, help="Objects timed."),
        method: list[str] = typer.Option(list(TARGETS_MS), "--method", help="Methods to time (repeatable)."),
        model: list[Path] = typer.Option([], "--model", help="Trained model file to time instead (repeatable)."),
        repeat: int = typer.Option(3, "--repeat", min=1, help="Runs per object; the best counts."),
        seed: int = typer.Option(1, "--seed", help="Simulation seed."),
        as_json: bool = typer.Option(False, "--json", help="Rows as a JSON list."),
    ):
        """Per-object inference on one core (window + representation + classifier) of each classifier method."""
        from evsort.inspection.models import read_model_file

        models = {read_model_file(p, tensors=False).method: p for p in model}
        unknown = sorted(set(method) - set(TARGETS_MS))
        if unknown:
            raise ConfigError(f"unknown method(s) {', '.join(unknown)}; use {', '.join(TARGETS_MS)}")
        rows = bench_classifiers(_samples(dataset, scene, objects, seed), list(method), models, repeat)
        if as_json:
            print(json.dumps(rows))
            return
        for r in rows:
            target = f" (target {r['target_ms']} ms)" if r["target_ms"] is not None else ""
            print(
                f"{r['method']:14s} {r['representation']:10s} {r['window']:6s} ROI {r['roi']}: "
                f"{r['ms_per_object']:8.2f} ms/object ({r['cpu_ms_per_object']:.2f} CPU){target}, "
                f"window + representation {r['window_and_representation_ms']:.2f} ms "
                f"({r['window_and_representation_cpu_ms']:.2f} CPU)"
            )
