"""Train the bundled demo models: HATS + linear SVM for each demo scene (the paper's Table 1 pairing).

    python -m evsort.app.demo_models [--scene conveyor|freefall] [--per-class N] [--seed S] [--work DIR]

    python -m evsort.app.demo_models --samples truth   (the samples cut along the ground truth instead)

The bundled models were made with the defaults: conveyor (beans) 120 samples
per class, free fall (balls) 60 per class, seed 1, samples from the tracker.

For each scene it makes a labelled object data set and trains ``hats_svm`` on
it with the paper's protocol (CBW window, 80/20 split), writing the model into
``datasets/demo/models/`` (a few hundred kB: the SVM's weights over the HATS
cells). ``evsort demo`` loads them. The samples come, by default, from the demo
pipeline's own tracker (``--samples tracker``): simulated recordings of
:data:`BATCH_OBJECTS` objects each (``evsort simulate --scene freefall|conveyor``,
seeds apart from the demo recordings'), tracked with the scene's preset — its
placement of the events in the ROI (``meanshift.placement = "lagged"``) is then
the one the model sees in use — and labelled by the truth object each track
follows (``evsort dataset extract --truth``); about ``N`` per class (as the
simulator's objects and the tracker's matches fall). ``--samples truth`` cuts
them along the ground-truth tracks instead (``evsort dataset make --scene
beans|balls --per-class N --seed S``: exactly N per class).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

#: Demo scene → (data-set scene, model file name, samples per class of the bundled model).
SCENES = {
    "conveyor": ("beans", "beans_hats_svm.safetensors", 120),
    "freefall": ("balls", "balls_hats_svm.safetensors", 60),
}

#: Objects per simulated recording of the tracker's training samples.
BATCH_OBJECTS = 20
#: Recordings beyond the count that N per class needs, for the objects the tracker does not match.
SPARE_BATCHES = 1


def _simulate_batch(job: tuple) -> str:
    """Write one simulated recording (events only) and its truth; returns its path."""
    from evsort.datasets.synthetic import simulate

    scene, seed, path = job
    simulate(scene=scene, objects=BATCH_OBJECTS, seed=seed, frames=False).write(path)
    return str(path)


def tracked_dataset(scene: str, out: Path, per_class: int, seed: int, work: Path, jobs: int = 1) -> Path:
    """Samples of ``scene`` (a demo scene) as the demo pipeline's tracker hands them on, labelled from the truth.

    Simulates recordings of :data:`BATCH_OBJECTS` objects (seeds from
    ``datasets.make.batch_seed(seed, 99, k)``: apart from the data-set builder's and
    the demo recordings'), then runs ``evsort dataset extract --truth`` with the
    scene's preset over them into ``out``.
    """
    from evsort.datasets.make import SCENES as DATA_SCENES
    from evsort.datasets.make import batch_seed

    n_classes = len(DATA_SCENES[SCENES[scene][0]].class_names)
    n = math.ceil(per_class * n_classes / BATCH_OBJECTS) + SPARE_BATCHES
    folder = work / f"{scene}_tracked_{per_class}_{seed}"
    folder.mkdir(parents=True, exist_ok=True)
    todo = [(scene, batch_seed(seed, 99, k), folder / f"{scene}_{k:03d}.aedat4") for k in range(n)]
    todo = [j for j in todo if not j[2].exists()]
    if todo:
        with ProcessPoolExecutor(max(1, jobs)) as pool:
            for path in pool.map(_simulate_batch, todo):
                print(f"simulated {path}")
    recs = sorted(str(p) for p in folder.glob(f"{scene}_*.aedat4"))[:n]
    cmd = [sys.executable, "-m", "evsort.app", "dataset", "extract", *recs, "--truth", str(folder), "--config", scene,
           "--out", str(out)]
    subprocess.run(cmd, check=True)
    return out


def train_demo_models(
    per_class: int | None = None,
    seed: int = 1,
    work: Path | None = None,
    scenes=tuple(SCENES),
    jobs: int = 1,
    out_dir: Path | None = None,
    samples: str = "tracker",
) -> dict:
    from evsort.datasets import demo
    from evsort.datasets.classify import train
    from evsort.datasets.make import build_dataset
    from evsort.plugins.classifiers.training import TrainOptions

    work = Path(work or Path.cwd() / "demo-models-work")
    work.mkdir(parents=True, exist_ok=True)
    out_dir = Path(out_dir or demo.HERE / "models")
    out_dir.mkdir(parents=True, exist_ok=True)
    reports = {}
    for scene in scenes:
        ds_scene, fname, default_n = SCENES[scene]
        n = per_class or default_n
        if samples == "tracker":
            data = work / f"{ds_scene}_{n}_tracked.h5"
            if not data.exists():
                tracked_dataset(scene, data, n, seed, work, jobs)
            made = f"{scene} preset's tracker on simulated recordings, evsort dataset extract --truth"
        else:
            data = work / f"{ds_scene}_{n}.h5"
            if not data.exists():
                build_dataset(ds_scene, data, per_class=n, seed=seed, jobs=jobs, progress=print)
            made = f"evsort dataset make --scene {ds_scene} --per-class {n} --seed {seed}"
        cmd = (
            f"python -m evsort.app.demo_models --scene {scene} --per-class {n} --seed {seed} --samples {samples}  "
            f"({made}; hats_svm)"
        )
        _, report = train(data, TrainOptions("hats_svm", seed=seed, command=cmd), out=out_dir / fname)
        test = report.get("metrics", {}).get("test") or report.get("test") or {}
        reports[scene] = {
            "model": str(out_dir / fname),
            "test_accuracy": test.get("accuracy"),
            "bytes": (out_dir / fname).stat().st_size,
        }
        print(json.dumps({scene: reports[scene]}))
    return reports


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evsort.app.demo_models", description=__doc__.splitlines()[0])
    ap.add_argument("--per-class", type=int, default=None, help="Samples per class (default: per scene, see above)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--work", type=Path, default=None, help="Where the data sets are written (default ./demo-models-work)"
    )
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--scene", action="append", choices=list(SCENES))
    ap.add_argument(
        "--samples",
        choices=("tracker", "truth"),
        default="tracker",
        help="Training samples from the demo preset's tracker (default) or cut along the ground truth",
    )
    a = ap.parse_args(argv)
    train_demo_models(a.per_class, a.seed, a.work, tuple(a.scene or SCENES), a.jobs, samples=a.samples)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
