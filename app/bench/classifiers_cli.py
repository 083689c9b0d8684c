"""``evsort bench classifiers``: per-object inference time on one core, window + representation + classifier.

Each method runs with the input it is trained on (HATS + SVM after CBW, ResNet-18 on HATS after CBW,
MatrixLSTM over the whole stream, ...). The weights are the initial ones unless ``--models`` gives trained
model files: inference costs the same either way. Objects are classified one at a time (what a sorter needs),
and the time of the window + representation alone is measured beside the total.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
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


def _best_of(fns: dict, samples, repeat: int) -> dict[str, tuple[float, float]]:
    """Per function: median over objects of the best of ``repeat`` runs per object, seconds (wall, this process's CPU).

    The functions take turns on each object (a, b, a, b, ...), so a machine that gets busier or quieter during
    the run moves them alike. On a shared machine the wall time also counts the waits for a core; the CPU time
    does not.
    """
    walls: dict[str, list[float]] = {k: [] for k in fns}
    cpus: dict[str, list[float]] = {k: [] for k in fns}
    for s in samples:
        wall = dict.fromkeys(fns, float("inf"))
        cpu = dict.fromkeys(fns, float("inf"))
        for _ in range(repeat):
            for k, fn in fns.items():
                t0, c0 = time.perf_counter(), time.process_time()
                fn(s)
                wall[k] = min(wall[k], time.perf_counter() - t0)
                cpu[k] = min(cpu[k], time.process_time() - c0)
        for k in fns:
            walls[k].append(wall[k])
            cpus[k].append(cpu[k])
    return {k: (float(np.median(walls[k])), float(np.median(cpus[k]))) for k in fns}


def _prep(clf):
    """Window + representation alone, as the classifier computes them."""
    from evsort.plugins.classifiers import inputs
    from evsort.plugins.classifiers.methods import MatrixLstmClassifier, RecencyClassifier

    spec = clf.input_spec
    if isinstance(clf, MatrixLstmClassifier):
        return lambda s: inputs.window_events(s, spec["window"])
    if isinstance(clf, RecencyClassifier):
        return lambda s: clf.frames_of([s])
    return lambda s: inputs.make_inputs([s], spec)


def _fed_by_stages(clf, samples) -> list | None:
    """The samples after ``cbw`` and ``hats`` stages set as the model's spec (what a pipeline feeds the classifier),
    or None when the model's input is not one those stages make."""
    import copy

    from evsort.inspection.registry import registry
    from evsort.inspection.stages import StreamContext
    from evsort.plugins.classifiers import inputs

    spec = clf.input_spec
    if spec.get("representation") != "hats" or spec["window"].get("kind") != "cbw":
        return None
    stages = [
        registry.get("cbw")(inputs._cbw_params(spec["window"])),
        registry.get("hats")(inputs._hats_stage_params(dict(spec.get("params", {})))),
    ]
    for st in stages:
        st.setup(StreamContext(samples[0].roi_size, samples[0].roi_size))
    out = []
    for s in samples:
        s = copy.copy(s)
        s.features = dict(s.features)
        for st in stages:
            s = st.process(s) or s
        out.append(s)
    return out


def _carrying_curve(clf, samples) -> list | None:
    """The samples carrying the contrast curve of their span for the model's CBW window, as a tracker with
    ``placement = "lagged"`` and ``curve_window_us`` hands them on (it counts the curve while the track lives), or
    None for a model that does not read it (only the one-object HATS + SVM path does: one-interval CBW + HATS)."""
    import copy

    from evsort.plugins.classifiers import inputs
    from evsort.plugins.windows import contrast_curve, sample_span
    from evsort.plugins.windows.incremental import CONTRAST_CURVE_KEY, ContrastCurve

    if getattr(clf, "one_object", None) is None:
        return None
    w = inputs._cbw_params(clf.input_spec["window"])
    out = []
    for s in samples:
        span = sample_span(s)
        _, counts = contrast_curve(s.events, span, window_us=w["window_us"], rho=w["rho"], step_us=w["step_us"])
        s = copy.copy(s)
        s.features = {**s.features, CONTRAST_CURVE_KEY: ContrastCurve(span[0], w["window_us"], w["rho"],
                                                                      w["step_us"], counts)}
        out.append(s)
    return out


def bench_classifiers(
    samples: list, methods: list[str], models: dict[str, Path], repeat: int = 3, runtimes: Sequence[str] = ("auto",)
) -> list[dict]:
    """One row per method and inference runtime: ms per object in total and for window + representation alone.

    The runtimes of one method take turns on each object (:func:`_best_of`). Models on HATS after CBW (HATS + SVM,
    ResNet-18's default) also give the classifier step alone when ``cbw`` + ``hats`` stages fed the sample (the
    pipeline's reuse path); HATS + SVM also the whole step on samples that carry their contrast curve (the
    lagged tracker's, ``with_carried_curve_*``, HATS + SVM: only the argmax of CBW is left).
    """
    import torch

    from evsort.inspection.models import load_model
    from evsort.plugins.classifiers.methods import TorchClassifier, untrained_classifier
    from evsort.plugins.classifiers.runtime import RUNTIME_ENV, requested_runtime

    torch.set_num_threads(1)
    if not samples:
        raise ConfigError("no objects to time")
    runtimes = [requested_runtime(r) for r in runtimes]
    roi = samples[0].roi_size
    rows = []
    previous = os.environ.get(RUNTIME_ENV)
    try:
        for m in methods:
            classifiers = {}
            for r in runtimes:
                os.environ[RUNTIME_ENV] = r
                clf = load_model(models[m]) if m in models else untrained_classifier(m, roi, ["a", "b", "c", "d"])
                t0 = time.process_time()
                if isinstance(clf, TorchClassifier):
                    clf.prepare()  # the export to the runtime, timed apart: a stage does it at set-up
                prepare_s = time.process_time() - t0
                clf.predict_scores(samples[:1])  # warm-up: numba compilation, the runtime's first-call set-up
                name = clf.runner().name if isinstance(clf, TorchClassifier) else "numpy"
                classifiers.setdefault(name, (clf, prepare_s))  # auto and its choice are one runtime
            fns = {k: (lambda s, c=c: c.predict_scores([s])) for k, (c, _) in classifiers.items()}
            some = next(iter(classifiers.values()))[0]
            fns["prep"] = _prep(some)
            fed = _fed_by_stages(some, samples)
            carrying = _carrying_curve(some, samples)
            times = _best_of(fns, samples, repeat)
            after = _best_of({k: fns[k] for k in classifiers}, fed, repeat) if fed else None
            curve = _best_of({k: fns[k] for k in classifiers}, carrying, repeat) if carrying else None
            spec = some.input_spec
            for name, (_, prepare_s) in classifiers.items():
                total, rep = times[name], times["prep"]
                row = {
                    "method": m,
                    "runtime": name,
                    "representation": spec.get("representation"),
                    "window": spec["window"]["kind"],
                    "roi": roi,
                    "objects": len(samples),
                    "ms_per_object": 1e3 * total[0],
                    "cpu_ms_per_object": 1e3 * total[1],
                    "window_and_representation_ms": 1e3 * rep[0],
                    "window_and_representation_cpu_ms": 1e3 * rep[1],
                    "prepare_cpu_s": prepare_s,
                    "target_ms": TARGETS_MS.get(m),
                    "trained": m in models,
                }
                if after is not None:
                    row["classifier_after_stages_ms"] = 1e3 * after[name][0]
                    row["classifier_after_stages_cpu_ms"] = 1e3 * after[name][1]
                if curve is not None:  # CBW's curve counted before the decision (lagged placement): the rest
                    row["with_carried_curve_ms"] = 1e3 * curve[name][0]
                    row["with_carried_curve_cpu_ms"] = 1e3 * curve[name][1]
                rows.append(row)
    finally:
        if previous is None:
            os.environ.pop(RUNTIME_ENV, None)
        else:
            os.environ[RUNTIME_ENV] = previous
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
        runtime: list[str] = typer.Option(
            ["auto"], "--runtime", help="Inference runtime of the torch models: auto, onnxruntime, torch (repeatable)."
        ),
        seed: int = typer.Option(1, "--seed", help="Simulation seed."),
        as_json: bool = typer.Option(False, "--json", help="Rows as a JSON list."),
    ):
        """Per-object inference on one core (window + representation + classifier) of each classifier method."""
        from evsort.inspection.models import read_model_file

        models = {read_model_file(p, tensors=False).method: p for p in model}
        unknown = sorted(set(method) - set(TARGETS_MS))
        if unknown:
            raise ConfigError(f"unknown method(s) {', '.join(unknown)}; use {', '.join(TARGETS_MS)}")
        rows = bench_classifiers(_samples(dataset, scene, objects, seed), list(method), models, repeat, runtime)
        if as_json:
            print(json.dumps(rows))
            return
        for r in rows:
            target = f" (target {r['target_ms']} ms)" if r["target_ms"] is not None else ""
            after = r.get("classifier_after_stages_ms")
            fed = f", after cbw + hats stages {after:.3f} ms" if after is not None else ""
            if r.get("with_carried_curve_cpu_ms") is not None:
                fed += f", with the tracker's curve {r['with_carried_curve_cpu_ms']:.3f} CPU ms"
            print(
                f"{r['method']:14s} {r['runtime']:11s} {r['representation']:10s} {r['window']:6s} ROI {r['roi']}: "
                f"{r['ms_per_object']:8.2f} ms/object ({r['cpu_ms_per_object']:.2f} CPU){target}, "
                f"window + representation {r['window_and_representation_ms']:.2f} ms "
                f"({r['window_and_representation_cpu_ms']:.2f} CPU){fed}"
            )
