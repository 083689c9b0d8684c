"""The held-out tables of ``heldout.md``: models scored on a fresh data set, side by side and paired.

``python docs/results/heldout.py EVAL_DIR MODEL_NAME ...`` reads ``EVAL_DIR/MODEL_NAME/confusion.json`` as written by
``evsort evaluate SET.h5 --model MODEL_NAME.safetensors --split all --errors --out EVAL_DIR/MODEL_NAME`` and prints,
in markdown, one row per model (accuracy with its 95 % Wilson interval, errors per class, CPU time per object
where the evaluation recorded it) and the paired difference of every model against the first one named, counted on
the same samples.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from evsort.datasets.experiment import paired_difference


def load(eval_dir: Path, name: str) -> dict:
    return json.loads((eval_dir / name / "confusion.json").read_text())


def errors_by_class(res: dict) -> str:
    m = res["confusion"]
    parts = []
    for i, c in enumerate(res["classes"]):
        wrong = sum(m[i]) - m[i][i]
        parts.append(f"{c} {wrong} / {sum(m[i])}")
    return ", ".join(parts)


def table(eval_dir: Path, names: list[str]) -> str:
    rows = [(n, load(eval_dir, n)) for n in names]
    lines = [
        "| model | method | accuracy % (95 % Wilson) | right / samples | wrong per class |",
        "|---|---|---|---|---|",
    ]
    for name, res in rows:
        lo, hi = res["ci95"]
        right = round(res["accuracy"] * res["samples"])
        lines.append(
            f"| `{name}` | {res['method']} | {100 * res['accuracy']:.2f} ({100 * lo:.2f}–{100 * hi:.2f}) "
            f"| {right} / {res['samples']} | {errors_by_class(res)} |"
        )
    first_name, first = rows[0]
    lines += ["", f"Paired against `{first_name}` on the same samples (95 % normal interval of the mean difference):"]
    lines += ["", "| model | difference, points | 95 % CI | right only with it / only with the first |"]
    lines += ["|---|---|---|---|"]
    for name, res in rows[1:]:
        d = paired_difference(first["per_sample"], res["per_sample"])
        if d is None:
            continue
        lines.append(
            f"| `{name}` | {100 * d['difference']:+.2f} | {100 * d['ci95'][0]:+.2f} to {100 * d['ci95'][1]:+.2f} "
            f"| {d['only_b_right']} / {d['only_a_right']} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(table(Path(sys.argv[1]), sys.argv[2:]))
