"""Accuracy, per-class precision and recall, confusion matrices.

Confusion matrices come as JSON and as a PNG drawn like the paper's Figures 11-18."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["confusion_matrix", "draw_confusion", "far_recall", "misclassified", "summary", "wilson_interval"]


def confusion_matrix(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> np.ndarray:
    """``m[i, j]``: samples of true class ``i`` predicted as ``j`` (a prediction of -1, unsure, is not counted)."""
    m = np.zeros((n_classes, n_classes), np.int64)
    ok = (y_true >= 0) & (y_pred >= 0)
    np.add.at(m, (y_true[ok], y_pred[ok]), 1)
    return m


def wilson_interval(correct: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of an accuracy ``correct / n`` (95 % for ``z = 1.96``), as fractions."""
    if n <= 0:
        return 0.0, 1.0
    p = correct / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def summary(confusion: np.ndarray, classes: Sequence[str]) -> dict:
    """Accuracy (from the confusion matrix, as the paper reports it) with its 95 % Wilson interval (``ci95``, as
    fractions), per-class precision/recall, counts."""
    m = np.asarray(confusion)
    total = int(m.sum())
    diag = np.diag(m)
    col = m.sum(axis=0)
    row = m.sum(axis=1)
    per_class = {
        c: {
            "precision": float(diag[i] / col[i]) if col[i] else 0.0,
            "recall": float(diag[i] / row[i]) if row[i] else 0.0,
            "support": int(row[i]),
        }
        for i, c in enumerate(classes)
    }
    return {
        "accuracy": float(diag.sum() / total) if total else 0.0,
        "ci95": list(wilson_interval(int(diag.sum()), total)),
        "classes": list(classes),
        "confusion": m.tolist(),
        "samples": total,
        "per_class": per_class,
    }


def misclassified(per_sample: dict, classes: Sequence[str]) -> list[dict]:
    """The wrongly classified samples of an evaluation's ``per_sample`` record: data-set index, true and predicted
    class name, and the winning score when the record has ``confidence``; in data-set order."""
    conf = per_sample.get("confidence")
    out = []
    for k, (i, t, p) in enumerate(zip(per_sample["indices"], per_sample["true"], per_sample["predicted"])):
        if t != p:
            row = {"index": int(i), "true": classes[t], "predicted": classes[p]}
            if conf is not None:
                row["confidence"] = float(conf[k])
            out.append(row)
    return sorted(out, key=lambda r: r["index"])


def far_recall(y_true: np.ndarray, scores: np.ndarray, threshold: float) -> dict:
    """Seed 000's figures at a confidence threshold, per class and averaged.

    A sample is *accepted* as class ``c`` when ``c`` wins and its score reaches
    ``threshold``. Recall = accepted positives / positives; FAR (false-acceptance
    rate) = accepted negatives / all negatives.
    """
    pred = scores.argmax(axis=1)
    conf = scores.max(axis=1)
    out: dict = {"threshold": float(threshold), "per_class": {}}
    recalls, fars = [], []
    for c in range(scores.shape[1]):
        acc = (pred == c) & (conf >= threshold)
        pos = y_true == c
        rec = float((acc & pos).sum() / pos.sum()) if pos.any() else 0.0
        far = float((acc & ~pos).sum() / (~pos).sum()) if (~pos).any() else 0.0
        out["per_class"][int(c)] = {"recall": rec, "far": far}
        recalls.append(rec)
        fars.append(far)
    out["recall"] = float(np.mean(recalls)) if recalls else 0.0
    out["far"] = float(np.mean(fars)) if fars else 0.0
    out["unsure"] = float((conf < threshold).mean()) if len(conf) else 0.0
    return out


def draw_confusion(confusion: np.ndarray, classes: Sequence[str], path, title: str = "") -> Path:
    """A PNG of the matrix: true class per row, predicted per column; each cell the relative frequency in bold
    and the absolute count in brackets, shaded by the relative frequency (the paper's layout)."""
    from PIL import Image, ImageDraw, ImageFont

    m = np.asarray(confusion, np.int64)
    n = m.shape[0]
    rows = m.sum(axis=1, keepdims=True)
    rel = np.divide(m, rows, out=np.zeros(m.shape, float), where=rows > 0)
    cell, left, top = 110, 130, 70 if title else 50
    width, height = left + n * cell + 20, top + n * cell + 60
    img = Image.new("RGB", (width, height), "white")
    d = ImageDraw.Draw(img)
    try:
        font = ImageFont.load_default(size=14)
        bold = ImageFont.load_default(size=18)
    except TypeError:  # Pillow < 10.1 has one fixed-size default font
        font = bold = ImageFont.load_default()
    if title:
        d.text((10, 10), title, fill="black", font=bold)
    for i in range(n):
        for j in range(n):
            x0, y0 = left + j * cell, top + i * cell
            shade = int(255 - 200 * rel[i, j])
            fill = (shade, shade, 255)
            d.rectangle([x0, y0, x0 + cell, y0 + cell], fill=fill, outline="grey")
            ink = "white" if rel[i, j] > 0.6 else "black"
            d.text((x0 + cell / 2, y0 + cell / 2 - 10), f"{100 * rel[i, j]:.2f}%", fill=ink, font=bold, anchor="mm")
            d.text((x0 + cell / 2, y0 + cell / 2 + 14), f"({m[i, j]})", fill=ink, font=font, anchor="mm")
        d.text((left - 8, top + i * cell + cell / 2), str(classes[i]), fill="black", font=font, anchor="rm")
        d.text((left + i * cell + cell / 2, top - 8), str(classes[i]), fill="black", font=font, anchor="ms")
    d.text((left + n * cell / 2, top + n * cell + 30), "predicted class", fill="black", font=font, anchor="mm")
    d.text((10, top - 30), "true class", fill="black", font=font)
    path = Path(path)
    img.save(path)
    return path
