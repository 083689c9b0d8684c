"""Build the paper-sized labelled data sets from the synthetic scenes.

``balls``: the free-fall scene, 4 classes (``rings_0`` … ``rings_3``) × 2000
samples, ROI 60. ``beans``: the conveyor scene, 9353 ``white`` and 9451
``borlotti`` samples, ROI 90 (ALGORITHMS.md §9).

The simulator runs in batches of objects, each batch a recording with its own
seed derived from the data set's seed and the batch number, and its objects are
cut out along their ground-truth tracks (:mod:`evsort.datasets.cropping`).
Each batch asks the scene for the labels still missing (when the scene lets a
caller choose labels); a sample whose class is already full is dropped, and
further rounds of batches fill what is still missing, so every class gets
exactly its count. Batches are planned before they run and gathered in order:
the file is the same whatever the number of worker processes.
"""

from __future__ import annotations

import inspect
import math
import os
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from evsort.inspection.errors import ConfigError


@dataclass(frozen=True)
class SceneSpec:
    """What a data set is made of."""

    name: str
    simulator_scene: str
    roi_size: int
    class_names: tuple[str, ...]
    paper_counts: tuple[int, ...]
    batch_objects: int
    sensor_size: tuple[int, int] = (346, 260)


SCENES: dict[str, SceneSpec] = {
    "balls": SceneSpec(
        "balls", "freefall", 60, ("rings_0", "rings_1", "rings_2", "rings_3"), (2000, 2000, 2000, 2000), 20
    ),
    "beans": SceneSpec("beans", "conveyor", 90, ("white", "borlotti"), (9353, 9451), 20),
}

#: Rounds of top-up batches before giving up on a class the scene does not produce.
MAX_ROUNDS = 20
#: A round is cut into at least this many batches (fewer only with fewer objects), so
#: small data sets still keep several workers busy; the cut depends on the counts
#: alone, never on the number of workers, so the file does not either.
MIN_BATCHES = 4


@dataclass(frozen=True)
class BatchJob:
    """One simulated recording: which objects to ask for and with which seed."""

    scene: str
    round: int
    number: int
    seed: int
    labels: tuple[str, ...]
    roi_size: int
    width: int
    height: int
    span: str
    min_events: int
    simulate_params: tuple = ()


@dataclass
class BuildReport:
    """What :func:`build_dataset` did."""

    path: Path
    class_counts: dict[str, int]
    batches: int = 0
    simulated_objects: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    events: int = 0


def batch_seed(seed: int, round_: int, number: int) -> int:
    """The seed of one batch, derived from the data set's seed (independent streams per batch)."""
    return int(np.random.SeedSequence([int(seed), int(round_), int(number)]).generate_state(1, np.uint32)[0])


def _simulate_accepts(name: str) -> bool:
    from .synthetic import simulate

    try:
        params = inspect.signature(simulate).parameters
    except (TypeError, ValueError):
        return False
    return name in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def run_batch(job: BatchJob) -> list:
    """Simulate one batch and cut its objects out (runs in a worker process)."""
    from .cropping import crop_recording
    from .synthetic import simulate

    kwargs = dict(job.simulate_params)
    if _simulate_accepts("labels"):
        kwargs["labels"] = list(job.labels)
    rec = simulate(
        scene=job.scene, objects=len(job.labels), seed=job.seed, width=job.width, height=job.height, **kwargs
    )
    source = f"synthetic:{job.scene}:seed={job.seed}"
    return list(crop_recording(rec, job.roi_size, source=source, span=job.span, min_events=job.min_events))


def _plan_round(
    spec: SceneSpec, missing: dict[str, int], seed: int, round_: int, batch_objects: int, **common
) -> list[BatchJob]:
    # top-up rounds ask for twice what is missing: a few more objects to simulate,
    # far fewer rounds when the scene loses objects or cannot be told their labels
    ask = {c: missing[c] * (2 if round_ else 1) for c in spec.class_names}
    labels = [c for c in spec.class_names for _ in range(ask[c])]
    if not labels:
        return []
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(round_), 0xBA7C]))
    labels = [labels[i] for i in rng.permutation(len(labels))]
    n_batches = max(math.ceil(len(labels) / batch_objects), min(MIN_BATCHES, len(labels)))
    size = math.ceil(len(labels) / n_batches)
    return [
        BatchJob(
            spec.simulator_scene,
            round_,
            k,
            batch_seed(seed, round_, k),
            tuple(labels[k * size : (k + 1) * size]),
            spec.roi_size,
            **common,
        )
        for k in range(n_batches)
    ]


def _ordered_results(
    jobs: list[BatchJob], n_workers: int, runner: Callable[[BatchJob], list]
) -> Iterator[tuple[BatchJob, list]]:
    """Run jobs, at most ``n_workers + 1`` in flight, and yield results in job order.

    A batch's samples are large (hundreds of thousands of events per object), so
    only one finished batch waits beside the running ones.
    """
    if n_workers <= 1:
        for job in jobs:
            yield job, runner(job)
        return
    with ProcessPoolExecutor(max_workers=n_workers, mp_context=get_context("spawn")) as pool:
        in_flight: list[tuple[BatchJob, Future]] = []
        it = iter(jobs)
        for job in it:
            in_flight.append((job, pool.submit(runner, job)))
            if len(in_flight) >= n_workers + 1:
                break
        while in_flight:
            job, fut = in_flight.pop(0)
            result = fut.result()
            nxt = next(it, None)
            if nxt is not None:
                in_flight.append((nxt, pool.submit(runner, nxt)))
            yield job, result


def build_dataset(
    scene: str,
    out,
    *,
    per_class: int | None = None,
    seed: int = 0,
    jobs: int = 1,
    batch_objects: int | None = None,
    span: str = "in_view",
    min_events: int = 1,
    compression: str = "gzip",
    simulate_params: dict | None = None,
    progress: Callable[[str], None] | None = None,
    runner: Callable[[BatchJob], list] = run_batch,
) -> BuildReport:
    """Simulate, cut out and write one labelled data set.

    Parameters
    ----------
    scene : {"balls", "beans"}
        Which data set (see :data:`SCENES`).
    out : str or os.PathLike
        The ``.h5`` file to write (overwritten).
    per_class : int, optional
        Samples per class; default the paper's counts.
    seed : int
        The data set's seed; the same seed gives the same file.
    jobs : int
        Worker processes simulating batches in parallel.
    batch_objects : int, optional
        Objects per simulated recording (default per scene).
    span, min_events :
        Passed to :func:`~evsort.datasets.cropping.crop_objects`.
    simulate_params : dict, optional
        Extra keyword arguments of ``simulate`` (stored in the file's metadata).
    progress : callable, optional
        Called with a line of text after each batch.
    """
    from evsort.inspection import __version__

    from .objects_h5 import ObjectDatasetWriter

    spec = SCENES.get(scene)
    if spec is None:
        raise ConfigError(f"unknown data-set scene {scene!r}; choose one of {', '.join(SCENES)}")
    if per_class is not None and per_class < 1:
        raise ConfigError(f"--per-class must be at least 1, not {per_class}")
    if jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, not {jobs}")
    targets = dict(
        zip(spec.class_names, spec.paper_counts if per_class is None else (per_class,) * len(spec.class_names))
    )
    batch_objects = int(batch_objects or spec.batch_objects)
    if batch_objects < 1:
        raise ConfigError(f"batch size must be at least 1 object, not {batch_objects}")
    sim = dict(simulate_params or {})
    for reserved in ("labels", "objects", "seed", "scene", "width", "height"):
        if reserved in sim:
            raise ConfigError(f"simulator parameter {reserved!r} is set by the data-set builder, not by hand")
    w, h = spec.sensor_size
    if runner is run_batch:
        # check the parameters here, before any worker starts (planning zero objects is cheap)
        from .synthetic import simulate

        simulate(scene=spec.simulator_scene, objects=0, seed=0, width=w, height=h, **sim)
    common = dict(width=w, height=h, span=span, min_events=int(min_events), simulate_params=tuple(sorted(sim.items())))
    generator = {
        "builder": "evsort.datasets.make",
        "evsort_version": __version__,
        "scene": spec.name,
        "simulator_scene": spec.simulator_scene,
        "seed": int(seed),
        "class_counts": targets,
        "batch_objects": batch_objects,
        "batch_seeds": "numpy SeedSequence([seed, round, batch]).generate_state(1, uint32)[0]",
        "span": span,
        "min_events": int(min_events),
        "simulate_params": sim,
        "sensor_size": [w, h],
    }
    out = Path(out)
    report = BuildReport(out, {c: 0 for c in spec.class_names})
    missing = dict(targets)
    with ObjectDatasetWriter(
        out, spec.roi_size, spec.sensor_size, class_names=spec.class_names, generator=generator, compression=compression
    ) as writer:
        for round_ in range(MAX_ROUNDS):
            planned = _plan_round(spec, missing, seed, round_, batch_objects, **common)
            if not planned:
                break
            for job, samples in _ordered_results(planned, jobs, runner):
                report.batches += 1
                report.simulated_objects += len(job.labels)
                for s in samples:
                    if s.label in missing and missing[s.label] > 0:
                        writer.append(s)
                        missing[s.label] -= 1
                        report.class_counts[s.label] += 1
                        report.events += s.n_events
                    else:
                        report.dropped[str(s.label)] = report.dropped.get(str(s.label), 0) + 1
                if progress is not None:
                    done = sum(report.class_counts.values())
                    progress(f"batch {report.batches} (round {round_}): {done}/{sum(targets.values())} samples")
        short = {c: k for c, k in missing.items() if k > 0}
        if short:
            raise ConfigError(
                f"the {spec.simulator_scene} scene produced too few samples after {MAX_ROUNDS} rounds; still missing "
                f"{short} "
                f"({os.fspath(out)} holds what was made)"
            )
    return report
