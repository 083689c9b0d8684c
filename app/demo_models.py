"""Train the bundled demo models: HATS + linear SVM for each demo scene (the paper's Table 1 pairing).

    python -m evsort.app.demo_models [--per-class N] [--seed S] [--work DIR]

For each scene it makes a labelled object data set from the synthetic
simulator (``evsort dataset make --scene beans|balls --per-class N --seed S``;
seeds differ from the demo recordings'), trains ``hats_svm`` on it with the
paper's protocol (CBW window, 80/20 split) and writes the model into
``datasets/demo/models/`` (a few hundred kB: the SVM's weights over the HATS
cells). ``evsort demo`` loads them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

#: Demo scene → (data-set scene, model file name).
SCENES = {"conveyor": ("beans", "beans_hats_svm.safetensors"), "freefall": ("balls", "balls_hats_svm.safetensors")}


def train_demo_models(per_class: int = 120, seed: int = 1, work: Path | None = None, scenes=tuple(SCENES),
                      jobs: int = 1, out_dir: Path | None = None) -> dict:
    from evsort.datasets import demo
    from evsort.datasets.make import build_dataset
    from evsort.plugins.classifiers.api import train
    from evsort.plugins.classifiers.training import TrainOptions

    work = Path(work or Path.cwd() / "demo-models-work")
    work.mkdir(parents=True, exist_ok=True)
    out_dir = Path(out_dir or demo.HERE / "models")
    out_dir.mkdir(parents=True, exist_ok=True)
    reports = {}
    for scene in scenes:
        ds_scene, fname = SCENES[scene]
        data = work / f"{ds_scene}_{per_class}.h5"
        if not data.exists():
            build_dataset(ds_scene, data, per_class=per_class, seed=seed, jobs=jobs, progress=print)
        cmd = (f"python -m evsort.app.demo_models --per-class {per_class} --seed {seed}  "
               f"(evsort dataset make --scene {ds_scene} --per-class {per_class} --seed {seed}; hats_svm)")
        _, report = train(data, TrainOptions("hats_svm", seed=seed, command=cmd), out=out_dir / fname)
        test = report.get("metrics", {}).get("test") or report.get("test") or {}
        reports[scene] = {"model": str(out_dir / fname), "test_accuracy": test.get("accuracy"),
                          "bytes": (out_dir / fname).stat().st_size}
        print(json.dumps({scene: reports[scene]}))
    return reports


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evsort.app.demo_models", description=__doc__.splitlines()[0])
    ap.add_argument("--per-class", type=int, default=120)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--work", type=Path, default=None, help="Where the data sets are written (default ./demo-models-work)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--scene", action="append", choices=list(SCENES))
    a = ap.parse_args(argv)
    train_demo_models(a.per_class, a.seed, a.work, tuple(a.scene or SCENES), a.jobs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
