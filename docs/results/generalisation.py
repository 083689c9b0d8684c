"""Test every model of docs/results on data sets generated outside the training ranges; write generalisation.md.

    python docs/results/generalisation.py MODELS_DIR --balls balls_ood.h5 --beans beans_ood.h5

Models are named ``<scene>_<row>.safetensors`` by ``evsort experiment``; each is evaluated on all samples
of the out-of-range set of its scene.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from evsort.datasets.classify import evaluate
from evsort.inspection.models import read_model_file
from evsort.plugins.classifiers.evaluation import wilson_interval

HERE = Path(__file__).resolve().parent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("models", type=Path)
    ap.add_argument("--balls", type=Path)
    ap.add_argument("--beans", type=Path)
    args = ap.parse_args()
    sets = {k: v for k, v in (("balls", args.balls), ("beans", args.beans)) if v is not None}
    rows = []
    for model in sorted(args.models.glob("*.safetensors")):
        scene, _, key = model.stem.partition("_")
        if scene not in sets:
            continue
        meta = read_model_file(model, tensors=False).metadata
        res = evaluate(sets[scene], model, split="all")
        test = (meta.get("metrics") or {}).get("test") or {}
        rows.append(
            {
                "scene": scene,
                "row": key,
                "method": meta["method"],
                "representation": meta["input"].get("representation"),
                "in_range": test.get("accuracy"),
                "in_range_samples": test.get("samples"),
                "out_of_range": res["accuracy"],
                "out_of_range_samples": res["samples"],
                "confusion": res["confusion"],
            }
        )
        print(f"{scene} {key}: {100 * res['accuracy']:.2f} %", flush=True)
    (HERE / "generalisation.json").write_text(json.dumps(rows, indent=1))
    lines = [
        "# Out-of-range generalisation",
        "",
        "Each model of the tables, trained on the wide-randomised synthetic set, tested on every sample of a set",
        "generated with parameters outside the training ranges (see README.md). Sets: "
        + ", ".join(f"{scene} `{path.name}`" for scene, path in sets.items())
        + "; models from "
        + f"`{args.models}`. Out of range: accuracy with its 95 % Wilson interval (samples).",
        "",
        "| scene | model | method | representation | held-out test % (in range) | out of range % |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        inr = "–" if r["in_range"] is None else f"{100 * r['in_range']:.2f} ({r['in_range_samples']})"
        lines.append(
            f"| {r['scene']} | {r['row']} | {r['method']} | {r['representation']} | {inr} | "
            f"{100 * r['out_of_range']:.2f} {_interval(r)} ({r['out_of_range_samples']}) |"
        )
    (HERE / "generalisation.md").write_text("\n".join(lines) + "\n")


def _interval(r: dict) -> str:
    n = int(r["out_of_range_samples"])
    lo, hi = wilson_interval(round(r["out_of_range"] * n), n)
    return f"({100 * lo:.1f}–{100 * hi:.1f})"


if __name__ == "__main__":
    main()
