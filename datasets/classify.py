"""Train and evaluate classifiers on object data sets (what ``evsort train`` / ``evaluate`` / ``experiment`` call).

>>> from evsort.datasets.classify import train, evaluate
>>> from evsort.plugins.classifiers.training import TrainOptions
>>> clf, report = train("balls.h5", TrainOptions("hats_svm"), out="balls_hats_svm.safetensors")
>>> result = evaluate("balls.h5", clf)          # the held-out test split of balls.h5
>>> result["accuracy"], result["confusion"]
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from evsort.inspection.errors import ConfigError
from evsort.inspection.models import Classifier, load_model
from evsort.plugins.classifiers.evaluation import confusion_matrix, far_recall, summary
from evsort.plugins.classifiers.methods import get_method
from evsort.plugins.classifiers.training import Split, TrainOptions

from .objects_h5 import ObjectDataset
from .splits import stratified_split

__all__ = ["dataset_fingerprint", "evaluate", "predict_dataset", "split_dataset", "train"]


def split_dataset(labels: np.ndarray, seed: int, test_fraction: float = 0.2, val_fraction: float = 0.1) -> Split:
    """The paper's split: ``test_fraction`` for testing, ``val_fraction`` of the rest for validation.

    Stratified and seeded (:func:`~evsort.datasets.splits.stratified_split`).
    """
    train_share = 1.0 - test_fraction
    fractions = (train_share * (1.0 - val_fraction), train_share * val_fraction, test_fraction)
    labelled = np.flatnonzero(labels >= 0)
    parts = stratified_split(labels[labelled], fractions, seed)
    return Split(
        *(labelled[p] for p in parts),
        seed=int(seed),
        fractions=fractions,
        test_fraction=test_fraction,
        val_fraction=val_fraction,
    )


def dataset_fingerprint(ds) -> str:
    """SHA-256 of what identifies a data set's content: classes, generator metadata and the sample index."""
    h = hashlib.sha256()
    h.update(json.dumps(ds.class_names).encode())
    h.update(json.dumps(ds.generator, sort_keys=True, default=str).encode())
    h.update(np.ascontiguousarray(ds.index).tobytes())
    return h.hexdigest()[:32]


def _set_threads(n: int | None) -> None:
    if n:
        import torch

        torch.set_num_threads(int(n))


def train(dataset, options: TrainOptions, out=None, *, threads: int | None = None) -> tuple[Classifier, dict]:
    """Train ``options.method`` on a data set (its training split) and test it on the held-out split.

    Returns the classifier (saved to ``out`` when given) and a report: split, fit
    history, test metrics, times. The report is also the model's ``metrics`` and
    ``training`` metadata.
    """
    _set_threads(threads)
    method = get_method(options.method)
    ds = dataset if isinstance(dataset, ObjectDataset) else ObjectDataset(dataset)
    if len(ds.class_names) < 2:
        raise ConfigError(f"{ds.path}: a classifier needs at least two classes, the data set has {ds.class_names}")
    method.spec(options, ds.roi_size)  # an unknown representation or window fails here, before any work
    split = split_dataset(ds.labels, options.seed, options.test_fraction, options.val_fraction)
    for part, idx in (("training", split.train), ("test", split.test)):
        if len(idx) == 0 and (part == "training" or options.test_fraction > 0):
            raise ConfigError(f"{ds.path}: {len(ds)} samples leave no {part} samples with the split {split.fractions}")
    t0 = time.perf_counter()
    clf, fit = method.train(ds, split, options)
    train_seconds = time.perf_counter() - t0
    test = evaluate(ds, clf, indices=split.test) if len(split.test) else None
    history = fit.pop("history", [])
    meta = clf.metadata
    meta["dataset"] = {
        "path": os.fspath(ds.path),
        "fingerprint": dataset_fingerprint(ds),
        "samples": len(ds),
        "class_counts": {str(k): v for k, v in ds.class_counts().items()},
        "generator": ds.generator,
    }
    meta["training"] = {
        "command": options.command,
        "seed": options.seed,
        "split": split.describe(),
        "epochs": options.epochs,
        "patience": options.patience,
        "lr": options.lr,
        "batch_size": options.batch_size,
        "augment": options.augment,
        "seconds": train_seconds,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "history": history,
        **fit,
    }
    meta["metrics"] = {
        "test": {k: test[k] for k in ("accuracy", "samples", "confusion", "per_class")} if test else None,
        "val_accuracy": fit.get("best_val_accuracy"),
    }
    if out is not None:
        clf.save(out)
        clf.model_file.path = Path(out)
    report = {
        "method": options.method,
        "split": split.describe(),
        "train_seconds": train_seconds,
        "fit": fit,
        "test": test,
        "history": history,
    }
    return clf, report


def predict_dataset(
    ds: ObjectDataset, clf: Classifier, indices: Sequence[int] | None = None, batch_size: int = 64
) -> tuple[np.ndarray, np.ndarray]:
    """Scores ``(n, classes)`` and true labels of the chosen samples, mapped onto the model's classes."""
    sel = ds if indices is None else ds.subset(np.asarray(indices, np.int64))
    names = sel.class_names
    unknown = sorted({n for n, k in sel.class_counts().items() if n is not None and k} - set(clf.classes))
    if unknown:
        raise ConfigError(f"{ds.path}: classes {unknown} are not among the model's {clf.classes}")
    remap = np.array([clf.classes.index(n) if n in clf.classes else -1 for n in names] + [-1], np.int64)
    labels = remap[sel.labels]  # -1 → -1 through the last entry
    scores = []
    for batch in sel.iter_batches(batch_size):
        scores.append(clf.predict_scores(batch))
    s = np.concatenate(scores) if scores else np.empty((0, len(clf.classes)))
    return s, labels


def evaluate(
    dataset,
    model,
    *,
    indices: Sequence[int] | None = None,
    split: str = "auto",
    threshold: float | None = None,
    per_sample: bool = False,
) -> dict:
    """Accuracy, per-class precision/recall and the confusion matrix of a model on a data set.

    Parameters
    ----------
    dataset : path or ObjectDataset
    model : path or Classifier
    indices : optional
        Evaluate these samples only.
    split : {"auto", "test", "all"}
        ``auto``: the held-out test split when the data set is the one the model
        was trained on (same fingerprint), else every sample; ``test`` insists on it.
    threshold : float, optional
        Also report recall and false-acceptance rate at this confidence threshold.
    per_sample : bool
        Also return ``per_sample``: the data-set indices evaluated, their true and predicted
        class indices and the winning score (for paired comparisons of two models on the same
        samples, and for looking at the errors).
    """
    ds = dataset if isinstance(dataset, ObjectDataset) else ObjectDataset(dataset)
    clf = model if isinstance(model, Classifier) else load_model(model)
    used = "given"
    if indices is None:
        trained_on = clf.metadata.get("dataset", {}).get("fingerprint")
        same = trained_on is not None and trained_on == dataset_fingerprint(ds)
        if split == "test" and not same:
            raise ConfigError(
                f"{ds.path} is not the data set the model was trained on, so it has no held-out test split; "
                "use --split all"
            )
        if split in ("auto", "test") and same:
            tr = clf.metadata["training"]["split"]
            indices = split_dataset(ds.labels, tr["seed"], tr["test_fraction"], tr["val_fraction"]).test
            used = "test"
        elif split not in ("auto", "test", "all"):
            raise ConfigError(f"unknown split {split!r}; use auto, test or all")
        else:
            used = "all"
    evaluated = np.arange(len(ds)) if indices is None else np.asarray(indices, np.int64)
    t0 = time.perf_counter()
    scores, labels = predict_dataset(ds, clf, indices)
    seconds = time.perf_counter() - t0
    keep = labels >= 0
    m = confusion_matrix(
        labels[keep], scores[keep].argmax(axis=1) if keep.any() else np.empty(0, np.int64), len(clf.classes)
    )
    out = summary(m, clf.classes)
    out.update(method=clf.method, split=used, seconds=seconds, per_object_ms=1e3 * seconds / max(1, len(labels)))
    if threshold is not None:
        out["far_recall"] = far_recall(labels[keep], scores[keep], threshold)
    if per_sample:
        out["per_sample"] = {
            "indices": evaluated[keep].tolist(),
            "true": labels[keep].tolist(),
            "predicted": scores[keep].argmax(axis=1).tolist() if keep.any() else [],
            "confidence": scores[keep].max(axis=1).tolist() if keep.any() else [],
        }
    return out
