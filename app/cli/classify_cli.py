"""``evsort train`` / ``evaluate`` / ``experiment``: classifiers trained on object data sets, and the paper's tables.

``train`` follows the paper's protocol by default (stratified seeded 80/20 split, 10 % of
training for validation, early stopping after 5 epochs without gain or at 50 epochs, Adam
lr 1e-4, cross-entropy) and writes one ``.safetensors`` model file. Ctrl-C stops training
and keeps the best model so far.
"""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path
from typing import Optional

import typer

from evsort.inspection.errors import ConfigError


def _pairs(items: list[str], what: str) -> dict:
    """``KEY=VALUE`` options as a dict (numbers parsed, ``true``/``false`` as booleans)."""
    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{what} {item!r}: expected KEY=VALUE")
        v: object = value.strip()
        low = str(v).lower()
        if low in ("true", "false"):
            v = low == "true"
        else:
            for conv in (int, float):
                try:
                    v = conv(value)
                    break
                except ValueError:
                    pass
        out[key.strip()] = v
    return out


def _command_line() -> str:
    from .main import current_argv

    return "evsort " + " ".join(shlex.quote(a) for a in current_argv)


class _TrainProgress:
    """A rich progress bar over epochs and batches, showing the loss and the validation accuracy."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.bar = None
        self.task = None
        self.val = "-"

    def __enter__(self):
        if self.enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                TextColumn("{task.fields[info]}"),
                TimeElapsedColumn(),
                transient=False,
            )
            self.bar.__enter__()
            self.task = self.bar.add_task("preparing inputs", total=1, info="")
        return self

    def __call__(self, epoch, epochs, batch, batches, loss, val_acc):
        if self.bar is None:
            return
        if val_acc is not None:
            self.val = f"{100 * val_acc:.2f} %"
        self.bar.update(
            self.task,
            description=f"epoch {epoch}/{epochs}",
            completed=batch,
            total=batches,
            info=f"loss {loss:.4f}  val {self.val}",
        )

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.__exit__(*exc)
        return False


def _print_result(res: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    lo, hi = res["ci95"]
    console.print(
        f"accuracy {100 * res['accuracy']:.2f} % (95 % Wilson interval {100 * lo:.2f}-{100 * hi:.2f} %) "
        f"on {res['samples']} samples ({res.get('split', '')} split)",
        soft_wrap=True,
    )
    t = Table("class", "precision", "recall", "support")
    for c, v in res["per_class"].items():
        t.add_row(c, f"{100 * v['precision']:.2f} %", f"{100 * v['recall']:.2f} %", str(v["support"]))
    console.print(t)
    m = Table("true \\ predicted", *res["classes"])
    for c, row in zip(res["classes"], res["confusion"]):
        m.add_row(c, *(str(v) for v in row))
    console.print(m)
    wrong = res.get("misclassified")
    if wrong is not None:
        console.print(f"{len(wrong)} misclassified" + (":" if wrong else ""))
        for w in wrong:
            conf = f" (score {w['confidence']:.3f})" if "confidence" in w else ""
            console.print(f"  sample {w['index']}: {w['true']} called {w['predicted']}{conf}", soft_wrap=True)


def register(app: typer.Typer) -> None:
    @app.command("train")
    def train_cmd(
        dataset: Path = typer.Argument(..., help="Object data set (.h5) from `evsort dataset make|cut|extract`."),
        method: str = typer.Option(
            ..., "--method", "-m", help="hats_svm, resnet18, matrixlstm, snn_spa, snn_surrogate or cnn_recency."
        ),
        out: Path = typer.Option(..., "--out", "-o", help="Model file to write (.safetensors)."),
        representation: Optional[str] = typer.Option(
            None,
            "--repr",
            help="Representation: hats, reconstruction, frames, recency, voxel_grid, histogram, time_surface, spikes "
            "(default per method).",
        ),
        window: Optional[str] = typer.Option(None, "--window", help="cbw, random or full (default per method)."),
        window_us: Optional[int] = typer.Option(
            None, "--window-us", min=1, help="Window length T, µs (default 2500 for ROI <= 60, else 1500)."
        ),
        param: list[str] = typer.Option([], "--param", help="Representation parameter KEY=VALUE (repeatable)."),
        hyper: list[str] = typer.Option(
            [], "--hyper", help="Method parameter KEY=VALUE, e.g. C=0.5, stem=small (repeatable)."
        ),
        epochs: int = typer.Option(50, "--epochs", min=1, help="At most this many epochs."),
        patience: int = typer.Option(5, "--patience", min=1, help="Stop after this many epochs without gain."),
        lr: float = typer.Option(1e-4, "--lr", min=0.0, help="Adam learning rate."),
        batch_size: int = typer.Option(32, "--batch-size", min=1, help="Samples per batch."),
        seed: int = typer.Option(0, "--seed", help="Seed of the split, the initial weights and the batches."),
        augment: bool = typer.Option(True, "--augment/--no-augment", help="Random flips and quarter turns."),
        threads: Optional[int] = typer.Option(None, "--threads", min=1, help="torch threads (default: torch's)."),
        as_json: bool = typer.Option(False, "--json", help="Print the training report as JSON."),
    ):
        """Train a classifier on a data set's training split; report its test accuracy; write the model file."""
        from evsort.datasets.classify import train
        from evsort.plugins.classifiers.training import TrainOptions

        if window is not None and window not in ("cbw", "random", "full"):
            raise ConfigError(f"--window {window!r}: use cbw, random or full")
        with _TrainProgress(not as_json and sys.stderr.isatty()) as progress:
            opts = TrainOptions(
                method,
                representation=representation,
                window=window,
                window_length_us=window_us,
                repr_params=_pairs(param, "--param"),
                hyper=_pairs(hyper, "--hyper"),
                epochs=epochs,
                patience=patience,
                lr=lr,
                batch_size=batch_size,
                seed=seed,
                augment=augment,
                progress=progress,
                command=_command_line(),
            )
            clf, report = train(dataset, opts, out=out, threads=threads)
        fit = report["fit"]
        if as_json:
            print(json.dumps({"model": str(out), **report}, default=str))
            return
        test = report["test"]
        line = f"{out}: {clf.method} on {clf.input_spec.get('representation')} ({clf.input_spec['window']['kind']})"
        if test:
            line += f", test accuracy {100 * test['accuracy']:.2f} % ({test['samples']} samples)"
        if fit.get("epochs_run"):
            line += f", {fit['epochs_run']} epochs (best {fit['best_epoch']})"
        line += f", {report['train_seconds']:.1f} s"
        print(line)
        if fit.get("interrupted"):
            print("interrupted: kept the best model so far", file=sys.stderr)

    @app.command("evaluate")
    def evaluate_cmd(
        dataset: Path = typer.Argument(..., help="Object data set (.h5)."),
        model: Path = typer.Option(..., "--model", help="Model file from `evsort train`."),
        split: str = typer.Option(
            "auto",
            "--split",
            help="auto: the held-out test split when DATASET is the training set, else all samples; test; all.",
        ),
        out: Optional[Path] = typer.Option(
            None, "--out", help="Folder for confusion.json and confusion.png (created)."
        ),
        threshold: Optional[float] = typer.Option(
            None, "--threshold", min=0.0, max=1.0, help="Also report recall and false-acceptance rate at it."
        ),
        threads: Optional[int] = typer.Option(None, "--threads", min=1, help="torch threads."),
        as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
        errors: bool = typer.Option(
            False,
            "--errors",
            help="Also list the misclassified samples (data-set index, true and predicted class, score) and keep "
            "every sample's prediction (per_sample) in the JSON.",
        ),
    ):
        """Accuracy, per-class precision/recall and the confusion matrix of a model on a data set."""
        from evsort.datasets.classify import evaluate
        from evsort.plugins.classifiers.evaluation import draw_confusion, misclassified

        if threads:
            import torch

            torch.set_num_threads(threads)
        res = evaluate(dataset, model, split=split, threshold=threshold, per_sample=errors)
        if errors:
            res["misclassified"] = misclassified(res["per_sample"], res["classes"])
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            (out / "confusion.json").write_text(json.dumps(res, indent=1))
            draw_confusion(
                res["confusion"],
                res["classes"],
                out / "confusion.png",
                title=f"{res['method']} on {dataset.name}: {100 * res['accuracy']:.2f} %",
            )
        if as_json:
            print(json.dumps(res))
        else:
            _print_result(res)

    @app.command("experiment")
    def experiment_cmd(
        table: str = typer.Argument(..., help="table1 (HATS + SVM, random vs CBW) or table2 (all methods)."),
        balls: Optional[Path] = typer.Option(None, "--balls", help="Balls data set (.h5)."),
        beans: Optional[Path] = typer.Option(None, "--beans", help="Beans data set (.h5)."),
        out: Path = typer.Option(Path("docs/results"), "--out", help="Folder for the tables and confusion matrices."),
        models_dir: Optional[Path] = typer.Option(
            None, "--models-dir", help="Where the trained models go (default OUT/models)."
        ),
        ood_balls: Optional[Path] = typer.Option(
            None, "--ood-balls", help="Balls made outside the training ranges: every model is also tested on them."
        ),
        ood_beans: Optional[Path] = typer.Option(None, "--ood-beans", help="The same for beans."),
        epochs: int = typer.Option(50, "--epochs", min=1, help="At most this many epochs per model."),
        lr: float = typer.Option(1e-4, "--lr", min=0.0, help="Adam learning rate (the paper: 1e-4)."),
        seed: int = typer.Option(0, "--seed", help="Seed of splits and training."),
        only: list[str] = typer.Option([], "--only", help="Run only this row (repeatable), e.g. hats_resnet18."),
        max_train: Optional[int] = typer.Option(None, "--max-train", min=1, help="Train on at most this many samples."),
        threads: Optional[int] = typer.Option(None, "--threads", min=1, help="torch threads."),
    ):
        """Run the paper's Table 1 or 2 on data sets; write a markdown table (paper vs ours), JSON and PNGs."""
        from evsort.datasets.experiment import run_experiment

        if threads:
            import torch

            torch.set_num_threads(threads)
        sets = {k: v for k, v in (("balls", balls), ("beans", beans)) if v is not None}
        ood = {k: v for k, v in (("balls", ood_balls), ("beans", ood_beans)) if v is not None}
        run_experiment(
            table,
            sets,
            out,
            models_dir=models_dir,
            ood=ood,
            epochs=epochs,
            lr=lr,
            seed=seed,
            only=list(only) or None,
            max_train=max_train,
            command=_command_line(),
            log=lambda line: print(line, flush=True),
        )
        print(f"wrote {out / (table + '.md')}")
