"""Scoring a sorting run against ground truth: what ended in which bin, and how well the valves were timed.

:class:`SortingSimulator` plays the sorter's world from the simulator's truth
file (labels, motion, spans): every truth object's centre follows its true
motion (``p0 + v0·τ + a·τ²/2``) to the ejection line, so its true crossing time
is known. Each result row is matched to the truth object whose true centre is
nearest the row's track state (at the state's time, within ``gate_px``,
one-to-one). Then per truth object:

* **correct**: ejected and in an eject class, or passed and not;
* **wrongly ejected**: ejected but not in an eject class;
* **missed**: in an eject class but passed, or never decided;
* **late**: decided too late to act (it passes the actuator);
* **unsure**: sent to the third bin.

Per class: yield (share of the class that reached its own bin) and purity (of
the objects labelled with the class, the share that truly are). Per bin: purity.
The eject-time error is ``predicted crossing − true crossing`` over every row
that has a crossing, so it measures the prediction whatever the decision.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from .errors import ConfigError
from .objects import TrackState
from .results import latest_revisions
from .sorting import EjectionLine, extrapolate, predict_crossing

__all__ = ["SortingScore", "SortingSimulator", "load_truth", "true_state"]

#: Bins objects end in, by row decision.
BIN_OF = {
    "eject": "eject",
    "pass": "pass",
    "late": "pass",
    "off_bar": "pass",
    "no_crossing": "pass",
    "unsure": "unsure",
}


def load_truth(path: str | os.PathLike) -> dict:
    try:
        with open(path, encoding="utf-8") as fh:
            truth = json.load(fh)
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"{path}: cannot read the truth file: {e}") from None
    if not isinstance(truth, dict) or not isinstance(truth.get("objects"), list):
        raise ConfigError(f"{path}: not a simulator truth file (no 'objects' list)")
    return truth


def true_state(obj: dict) -> TrackState:
    """The truth object's motion as a track state (px, px/ms, px/ms²) at its ``t0_us``."""
    m = obj["motion"]
    v, a = m["v0_px_s"], m.get("a_px_s2", (0.0, 0.0))
    return TrackState(
        int(obj.get("id", -1)),
        float(m["t0_us"]),
        float(m["p0_px"][0]),
        float(m["p0_px"][1]),
        v[0] / 1e3,
        v[1] / 1e3,
        a[0] / 1e6,
        a[1] / 1e6,
    )


def _pct(x: np.ndarray, q: float) -> float | None:
    return float(np.percentile(x, q)) if x.size else None


def _error_figures(errors: list[float]) -> dict:
    e = np.asarray(errors, np.float64)
    return {
        "n": int(e.size),
        "mean": float(e.mean()) if e.size else None,
        "abs_mean": float(np.abs(e).mean()) if e.size else None,
        "abs_p50": _pct(np.abs(e), 50),
        "abs_p99": _pct(np.abs(e), 99),
        "abs_max": float(np.abs(e).max()) if e.size else None,
    }


@dataclass
class SortingScore:
    """What a sorting run achieved against ground truth (counts of truth objects; times in µs)."""

    truth_objects: int
    decided: int
    matched: int
    spurious: int
    correct: int
    wrongly_ejected: int
    missed: int
    late: int
    unsure: int
    per_class: dict = field(default_factory=dict)
    bin_purity: dict = field(default_factory=dict)
    confusion: dict = field(default_factory=dict)
    eject_time_error_us: dict = field(default_factory=dict)
    per_object: list = field(default_factory=list)
    #: the same error of the first decisions (before the sorter refined them from the tracker's later states)
    first_eject_time_error_us: dict = field(default_factory=dict)
    revised: int = 0

    def as_dict(self) -> dict:
        return asdict(self)


class SortingSimulator:
    """Scores result rows against a truth file for one ejection line.

    Parameters
    ----------
    truth : dict
        The simulator's truth (``.truth.json`` content).
    line : EjectionLine
        The line the run sorted at (pixels).
    eject_classes : iterable of str
        Classes that belong in the eject bin.
    gate_px : float, optional
        Largest distance between a row's state and the true centre (default: half the truth's ROI).
    """

    def __init__(self, truth: dict, line: EjectionLine, eject_classes, gate_px: float | None = None):
        self.truth = truth
        self.line = line
        self.eject_classes = frozenset(eject_classes)
        self.gate_px = float(gate_px) if gate_px is not None else float(truth.get("roi_size", 60)) / 2.0
        self.objects = list(truth["objects"])
        self.states = [true_state(o) for o in self.objects]

    @classmethod
    def from_sorter_config(cls, truth: dict, config, **kwargs) -> SortingSimulator:
        """From an ``eject`` stage's config (its line, units and eject classes)."""
        k = config.px_per_mm if config.units == "mm" else 1.0
        line = EjectionLine.from_units(
            config.line[0], config.line[1], config.nozzles, config.nozzle_pitch, config.nozzle_offset, k
        )
        return cls(truth, line, config.eject_classes, **kwargs)

    def true_crossing_us(self, index: int) -> float | None:
        w, h = self.truth.get("sensor", (0, 0))
        c = predict_crossing(self.states[index], self.line, "ca", upstream=(w / 2.0, h / 2.0) if w else None)
        return c.t_us if c is not None else None

    def _match(self, rows: list[dict]) -> dict[int, int]:
        n, m = len(rows), len(self.objects)
        if not n or not m:
            return {}
        cost = np.full((n, m), np.inf)
        for i, r in enumerate(rows):
            t, x, y = r.get("state_t_us"), r.get("x_px"), r.get("y_px")
            if t is None or x is None or y is None:
                continue
            for j, st in enumerate(self.states):
                span = self.objects[j].get("t_in_view_us")
                if span and not (span[0] - 5000 <= t <= span[1] + 5000):
                    continue
                tx, ty = extrapolate(st, t)
                d = float(np.hypot(x - tx, y - ty))
                if d <= self.gate_px:
                    cost[i, j] = d
        big = 1e9
        ri, ci = linear_sum_assignment(np.where(np.isfinite(cost), cost, big))
        return {int(i): int(j) for i, j in zip(ri, ci) if cost[i, j] < big}

    def score(self, rows: list[dict]) -> SortingScore:
        """Score the rows of one recording (result rows as written by the sinks)."""
        rows = [r for r in latest_revisions(rows) if r.get("decision") is not None]
        match = self._match(rows)
        by_truth = {j: rows[i] for i, j in match.items()}
        counts = {"correct": 0, "wrongly_ejected": 0, "missed": 0, "late": 0, "unsure": 0}
        classes = list(self.truth.get("classes") or sorted({o["label"] for o in self.objects}))
        in_bin = {c: 0 for c in classes}
        of_class = {c: 0 for c in classes}
        bins: dict[str, dict[str, int]] = {}
        confusion: dict[str, dict[str, int]] = {c: {} for c in classes}
        errors = []
        first_errors = []
        per_object = []
        for j, obj in enumerate(self.objects):
            label = obj["label"]
            of_class[label] = of_class.get(label, 0) + 1
            should = label in self.eject_classes
            r = by_truth.get(j)
            t_true = self.true_crossing_us(j)
            decision = r["decision"] if r is not None else None
            b = BIN_OF.get(decision, "pass")
            bins.setdefault(b, {}).setdefault(label, 0)
            bins[b][label] += 1
            if decision == "late":
                counts["late"] += 1
            if decision == "unsure":
                counts["unsure"] += 1
                outcome = "unsure"
            elif b == "eject":
                outcome = "correct" if should else "wrongly_ejected"
            else:
                outcome = "missed" if should else "correct"
            if outcome in ("correct", "wrongly_ejected", "missed"):
                counts[outcome] += 1
            if outcome == "correct":
                in_bin[label] = in_bin.get(label, 0) + 1
            if r is not None:
                pred = r.get("label")
                confusion.setdefault(label, {}).setdefault(str(pred), 0)
                confusion[label][str(pred)] += 1
            err = None
            if r is not None and r.get("cross_t_us") is not None and t_true is not None:
                err = float(r["cross_t_us"]) - t_true
                errors.append(err)
                t0 = r.get("cross_t0_us")
                first_errors.append(float(t0) - t_true if t0 is not None else err)
            per_object.append(
                {
                    "truth_id": obj["id"],
                    "label": label,
                    "object_id": r["object_id"] if r else None,
                    "predicted": r.get("label") if r else None,
                    "decision": decision,
                    "outcome": outcome,
                    "true_cross_t_us": t_true,
                    "cross_t_error_us": err,
                }
            )
        labelled: dict[str, int] = {}
        right: dict[str, int] = {}
        for j, r in by_truth.items():
            labelled[r.get("label")] = labelled.get(r.get("label"), 0) + 1
            if r.get("label") == self.objects[j]["label"]:
                right[r["label"]] = right.get(r["label"], 0) + 1
        per_class = {
            c: {
                "objects": of_class.get(c, 0),
                "yield": in_bin.get(c, 0) / of_class[c] if of_class.get(c) else None,
                "purity": right.get(c, 0) / labelled[c] if labelled.get(c) else None,
                "bin": "eject" if c in self.eject_classes else "pass",
            }
            for c in classes
        }
        bin_purity = {}
        for b, members in bins.items():
            total = sum(members.values())
            if b == "unsure" or not total:
                continue
            ok = sum(v for k, v in members.items() if (k in self.eject_classes) == (b == "eject"))
            bin_purity[b] = ok / total
        err = _error_figures(errors)
        return SortingScore(
            len(self.objects),
            len(rows),
            len(match),
            len(rows) - len(match),
            per_class=per_class,
            bin_purity=bin_purity,
            confusion=confusion,
            eject_time_error_us=err,
            per_object=per_object,
            first_eject_time_error_us=_error_figures(first_errors),
            revised=sum(1 for r in by_truth.values() if (r.get("revision") or 0) > 0),
            **counts,
        )
