"""The paper's Tables 1 and 2, reproduced on object data sets (``evsort experiment table1|table2``).

Table 1: HATS + linear SVM, the random window against the contrast-based window.
Table 2: ResNet-18 on DAVIS frames, reconstructed frames and HATS (all after CBW),
MatrixLSTM over the whole stream, and the SPA-trained SNN; our surrogate-gradient
SNN and the recency CNN are added below the paper's rows.

Each run trains on the data set's training split (seeded, stratified, the
paper's protocol), reports the held-out test accuracy from the confusion matrix,
and writes ``tableN.md`` (the paper's numbers beside ours), ``tableN.json`` and
one confusion-matrix PNG per method and data set. Given data sets generated
outside the training ranges (``--ood-balls`` / ``--ood-beans``), each model is
also evaluated on all of their samples.
"""

from __future__ import annotations

import json
import math
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from evsort.inspection.errors import ConfigError
from evsort.plugins.classifiers.evaluation import draw_confusion, wilson_interval
from evsort.plugins.classifiers.training import TrainOptions

from .classify import evaluate, train

__all__ = ["TABLES", "Row", "run_experiment"]


@dataclass(frozen=True)
class Row:
    """One line of a table: a configuration and the paper's accuracies (None: not in the paper)."""

    key: str
    label: str
    method: str
    classifier: str
    paper_balls: float | None
    paper_beans: float | None
    options: dict = field(default_factory=dict)


TABLES: dict[str, list[Row]] = {
    "table1": [
        Row("hats_svm_random", "HATS, random window", "hats_svm", "linear SVM", 68.37, 97.77, {"window": "random"}),
        Row("hats_svm_cbw", "HATS, CBW", "hats_svm", "linear SVM", 88.69, 98.01, {"window": "cbw"}),
    ],
    "table2": [
        Row(
            "frames_resnet18",
            "Intensity frames",
            "resnet18",
            "ResNet-18",
            81.37,
            100.0,
            {"representation": "frames", "window": "cbw"},
        ),
        Row(
            "reconstruction_resnet18",
            "Reconstructed frames",
            "resnet18",
            "ResNet-18",
            92.37,
            98.86,
            {"representation": "reconstruction", "window": "cbw"},
        ),
        Row(
            "hats_resnet18", "HATS", "resnet18", "ResNet-18", 90.69, 99.04, {"representation": "hats", "window": "cbw"}
        ),
        Row("matrixlstm", "Matrix-LSTM", "matrixlstm", "ResNet18-Ev2Vid", 89.06, 99.44, {}),
        Row("snn_spa", "SPA", "snn_spa", "SNN", 58.69, 64.47, {}),
        Row("snn_surrogate", "Surrogate-gradient SNN (ours)", "snn_surrogate", "SNN", None, None, {}),
        Row("cnn_recency", "Recency + compact CNN, voting (ours)", "cnn_recency", "CNN", None, None, {}),
        # the whole span seen as 8 short windows of signed event counts, each classified and voted: a rotating
        # ball's stripes show in 2.5 ms and smear over a recency frame's quarter span (docs/results/README.md)
        Row(
            "cnn_windows",
            "Event counts in 8 windows + compact CNN, voting (ours)",
            "cnn_recency",
            "CNN",
            None,
            None,
            {"repr_params": {"frames": 8, "frame": "histogram", "frame_us": 2500}},
        ),
        Row(
            "snn_surrogate_votes",
            "Surrogate-gradient SNN, 8 windows voted (ours)",
            "snn_surrogate",
            "SNN",
            None,
            None,
            {"repr_params": {"frames": 8}},
        ),
        # the same with OFF and ON spikes as two input channels: a stripe's two edges stay apart (docs/results)
        Row(
            "snn_surrogate_polarity",
            "Surrogate-gradient SNN, ON/OFF spikes, 8 windows voted (ours)",
            "snn_surrogate",
            "SNN",
            None,
            None,
            {"repr_params": {"frames": 8, "polarity": True}},
        ),
    ],
}


def _epochs_and_lr(ours: dict) -> str:
    """``"N epochs, lr X"``; a method without epochs (the SVM) has no learning rate either: ``"- epochs"``."""
    if ours.get("epochs_run") is None:
        return "- epochs"
    return f"{ours['epochs_run']} epochs, lr {ours.get('lr', 1e-4):g}"


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{v:.2f}"


def paired_difference(a: dict, b: dict, z: float = 1.96) -> dict | None:
    """Accuracy of ``b`` minus that of ``a`` on the test samples both were evaluated on, with a normal-approximation
    interval of the mean paired difference (each sample counts +1, 0 or -1); None without common samples."""
    ca = dict(zip(a["indices"], (int(t == p) for t, p in zip(a["true"], a["predicted"]))))
    cb = dict(zip(b["indices"], (int(t == p) for t, p in zip(b["true"], b["predicted"]))))
    common = sorted(set(ca) & set(cb))
    if not common:
        return None
    d = [cb[i] - ca[i] for i in common]
    n = len(d)
    mean = sum(d) / n
    var = sum((x - mean) ** 2 for x in d) / max(n - 1, 1)
    half = z * math.sqrt(var / n)
    return {
        "difference": mean,
        "ci95": [mean - half, mean + half],
        "samples": n,
        "only_b_right": sum(x > 0 for x in d),
        "only_a_right": sum(x < 0 for x in d),
    }


def run_experiment(
    table: str,
    datasets: dict[str, str | Path],
    out_dir,
    *,
    models_dir=None,
    ood: dict[str, str | Path] | None = None,
    epochs: int = 50,
    lr: float = 1e-4,
    seed: int = 0,
    only: list[str] | None = None,
    max_train: int | None = None,
    command: str | None = None,
    log: Callable[[str], None] | None = None,
    progress=None,
) -> dict:
    """Train and test every row of ``table`` on each data set (``{"balls": path, "beans": path}``); write the results.

    Returns the results as written to ``tableN.json``.
    """
    rows = TABLES.get(table)
    if rows is None:
        raise ConfigError(f"unknown experiment {table!r}; use one of {', '.join(TABLES)}")
    if only:
        unknown = sorted(set(only) - {r.key for r in rows})
        if unknown:
            raise ConfigError(f"unknown row(s) {', '.join(unknown)} of {table}; rows: {', '.join(r.key for r in rows)}")
        rows = [r for r in rows if r.key in only]
    if not datasets:
        raise ConfigError("give at least one data set (--balls and/or --beans)")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    models_dir = Path(models_dir) if models_dir is not None else out_dir / "models"
    models_dir.mkdir(parents=True, exist_ok=True)
    ood = dict(ood or {})
    results: dict = {
        "table": table,
        "command": command,
        "seed": seed,
        "epochs": epochs,
        "max_train": max_train,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "rows": {},
        "commands": [command] if command else [],
    }
    previous = out_dir / f"{table}.json"
    if only and previous.exists():
        # a run of some rows updates those rows of the table already there and keeps the others
        try:
            old = json.loads(previous.read_text())
            results["rows"] = {k: v for k, v in old.get("rows", {}).items() if k in {r.key for r in TABLES[table]}}
            results["commands"] = [c for c in old.get("commands", []) if c] + results["commands"]
        except (OSError, ValueError):
            pass
    order = [r.key for r in TABLES[table]]
    for row in rows:
        kept = results["rows"].get(row.key, {}).get("ours", {})  # a run on one data set keeps the other's result
        entry: dict = {
            "label": row.label,
            "method": row.method,
            "classifier": row.classifier,
            "paper": {"balls": row.paper_balls, "beans": row.paper_beans},
            "ours": {k: v for k, v in kept.items() if k not in datasets},
        }
        for name, path in datasets.items():
            if log:
                log(f"{table} {row.key} on {name}: training")
            opts = TrainOptions(
                row.method,
                epochs=epochs,
                lr=lr,
                seed=seed,
                max_train=max_train,
                progress=progress,
                command=f"{command} [row {row.key}, {name}]" if command else None,
                **row.options,
            )
            model_path = models_dir / f"{name}_{row.key}.safetensors"
            t0 = time.perf_counter()
            clf, report = train(path, opts, out=model_path)
            seconds = time.perf_counter() - t0
            test = report["test"]
            paired = evaluate(path, clf, per_sample=True)["per_sample"]  # the same held-out split, per sample
            png = draw_confusion(
                test["confusion"],
                test["classes"],
                out_dir / f"{table}_{name}_{row.key}.png",
                title=f"{row.label} ({row.classifier}), {name}: {100 * test['accuracy']:.2f} %",
            )
            res = {
                "accuracy": test["accuracy"],
                "samples": test["samples"],
                "ci95": list(wilson_interval(sum(t == p for t, p in zip(paired["true"], paired["predicted"])),
                                             len(paired["true"]))),
                "per_sample": paired,
                "confusion": test["confusion"],
                "per_class": test["per_class"],
                "train_seconds": seconds,
                "epochs_run": report["fit"].get("epochs_run"),
                "lr": lr,
                "max_train": max_train,
                "model": str(model_path),
                "dataset": str(path),
                "png": png.name,
            }
            if name in ood:
                o = evaluate(ood[name], clf, split="all")
                res["ood"] = {
                    "accuracy": o["accuracy"],
                    "samples": o["samples"],
                    "confusion": o["confusion"],
                    "dataset": str(ood[name]),
                }
            entry["ours"][name] = res
            if log:
                extra = f", out of range {100 * res['ood']['accuracy']:.2f} %" if "ood" in res else ""
                log(
                    f"{table} {row.key} on {name}: {100 * test['accuracy']:.2f} % "
                    f"({test['samples']} test samples, {seconds:.0f} s){extra}"
                )
        results["rows"][row.key] = entry
        results["rows"] = {k: results["rows"][k] for k in order if k in results["rows"]}
        _write(out_dir, table, results, datasets, ood)
    return results


def _write(out_dir: Path, table: str, results: dict, datasets: dict, ood: dict) -> None:
    (out_dir / f"{table}.json").write_text(json.dumps(results, indent=1, default=str))
    # every data set a row has a result for, this run's or a kept one, in the paper's order
    shown = set(datasets) | {n for entry in results["rows"].values() for n in entry["ours"]}
    names = [n for n in ("balls", "beans") if n in shown] + sorted(shown - {"balls", "beans"})
    head = ["method", "classifier"]
    for n in names:
        head += [f"{n}: paper %", f"{n}: ours %"]
        if n in ood:
            head.append(f"{n}: ours, out of range %")
    lines = [f"# Table {table.removeprefix('table')} on the synthetic scenes", ""]
    if results.get("commands"):
        lines += ["Made by:", "", "```", *map(str, results["commands"]), "```", ""]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for entry in results["rows"].values():
        cells = [entry["label"], entry["classifier"]]
        for n in names:
            ours = entry["ours"].get(n)
            cells += [_pct(entry["paper"].get(n)), _ours_cell(ours)]
            if n in ood:
                cells.append(_pct(100 * ours["ood"]["accuracy"]) if ours and "ood" in ours else "–")
        lines.append("| " + " | ".join(cells) + " |")
    lines += _paired_lines(results, names)
    lines += ["", "Test samples, training time (this machine) and epochs run:", ""]
    for key, entry in results["rows"].items():
        for n, ours in sorted(entry["ours"].items(), key=lambda kv: names.index(kv[0])):
            lines.append(
                f"- {entry['label']}, {n}{' (' + Path(ours['dataset']).name + ')' if ours.get('dataset') else ''}: "
                f"{ours['samples']} test samples, {ours['train_seconds']:.0f} s, "
                f"{_epochs_and_lr(ours)}"
                f"{', at most ' + str(ours['max_train']) + ' training samples' if ours.get('max_train') else ''}; "
                f"confusion: ![{key} {n}]({ours['png']})"
            )
    (out_dir / f"{table}.md").write_text("\n".join(lines) + "\n")


def _ours_cell(ours: dict | None) -> str:
    """Our accuracy, with its 95 % Wilson interval where known."""
    if not ours:
        return "–"
    ci = ours.get("ci95")
    text = _pct(100 * ours["accuracy"])
    return f"{text} ({100 * ci[0]:.1f}–{100 * ci[1]:.1f})" if ci else text


def _paired_lines(results: dict, names: list[str]) -> list[str]:
    """Each row against the table's first row on the same test samples (the gain Table 1 is about)."""
    entries = list(results["rows"].values())
    lines = []
    for n in names:
        base = entries[0]["ours"].get(n) if entries else None
        if not base or "per_sample" not in base:
            continue
        for entry in entries[1:]:
            ours = entry["ours"].get(n)
            if not ours or "per_sample" not in ours or ours.get("dataset") != base.get("dataset"):
                continue  # sample indices pair up only within one data set file
            d = paired_difference(base["per_sample"], ours["per_sample"])
            if d is None:
                continue
            lines.append(
                f"- {n}: {entry['label']} − {entries[0]['label']}: {100 * d['difference']:+.1f} points "
                f"(95 % CI {100 * d['ci95'][0]:+.1f} to {100 * d['ci95'][1]:+.1f}, paired over the same "
                f"{d['samples']} test samples; right with only this window {d['only_b_right']}, with only the "
                f"other {d['only_a_right']})"
            )
    if not lines:
        return []
    return ["", "Ours: accuracy with its 95 % Wilson interval. Paired differences:", "", *lines]
