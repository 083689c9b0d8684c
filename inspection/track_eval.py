"""Scoring a tracker's objects against ground truth (the simulator's ``.truth.json``).

A tracked object is matched to the truth object whose track it follows: over
their common time, the median distance between the two centres must be within
``gate_px``. Matching is one-to-one (optimal assignment on that distance). The
figures: recall and precision of objects, centre RMS error over the truth's
fully-visible span, identity switches (a truth object covered by more than one
tracked object, or one tracked object following more than one truth object),
and the error of the fully-visible span's boundaries.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from .objects import ObjectSample


@dataclass
class TrackingScore:
    truth_objects: int
    found_objects: int
    matched: int
    recall: float
    precision: float
    centre_rms_px: float
    identity_switches: int
    span_start_error_us: float
    span_end_error_us: float
    per_object: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return asdict(self)


def _truth_xy(obj: dict, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tr = np.asarray(obj["track"], dtype=np.float64)
    return np.interp(t, tr[:, 0], tr[:, 1]), np.interp(t, tr[:, 0], tr[:, 2])


def _follow_distance(sample: ObjectSample, obj: dict) -> float:
    """Median centre distance over the common time, inf when they never coexist."""
    tr = sample.track
    ttr = np.asarray(obj["track"], dtype=np.float64)
    lo, hi = max(tr[0, 0], ttr[0, 0]), min(tr[-1, 0], ttr[-1, 0])
    sel = (tr[:, 0] >= lo) & (tr[:, 0] <= hi)
    if hi <= lo or sel.sum() < 2:
        return np.inf
    x, y = _truth_xy(obj, tr[sel, 0])
    return float(np.median(np.hypot(tr[sel, 1] - x, tr[sel, 2] - y)))


def truth_objects(truth: dict, min_visible_us: int = 1000) -> list[dict]:
    """Truth objects fully visible for at least ``min_visible_us`` (those a tracker must find)."""
    return [
        o
        for o in truth["objects"]
        if o.get("t_fully_visible_us") and o["t_fully_visible_us"][1] - o["t_fully_visible_us"][0] >= min_visible_us
    ]


def match_to_truth(samples: list[ObjectSample], objs: list[dict], gate_px: float = 10.0):
    """One-to-one matching of tracked samples to truth objects: (pairs [(i, j)], distance matrix)."""
    d = np.full((len(samples), len(objs)), np.inf)
    for i, s in enumerate(samples):
        for j, o in enumerate(objs):
            d[i, j] = _follow_distance(s, o)
    pairs = []
    if len(samples) and len(objs):
        cost = np.where(d <= gate_px, d, 1e9)
        r, c = linear_sum_assignment(cost)
        pairs = [(int(i), int(j)) for i, j in zip(r, c) if cost[i, j] < 1e9]
    return pairs, d


def score_tracking(
    samples: list[ObjectSample], truth: dict, gate_px: float = 10.0, min_visible_us: int = 1000
) -> TrackingScore:
    """Compare tracked ``samples`` with ``truth`` (the ``.truth.json`` dict).

    Only truth objects that were fully visible for at least ``min_visible_us``
    count as objects to find (an object that only grazes the sensor's edge has
    no full ROI to cut).
    """
    objs = truth_objects(truth, min_visible_us)
    n_t, n_f = len(objs), len(samples)
    pairs, d = match_to_truth(samples, objs, gate_px)
    # identity switches: extra tracked objects following an already matched truth object,
    # or a tracked object following two truth objects
    follows = d <= gate_px
    switches = int(max(0, (follows.sum(axis=0) - 1).clip(min=0).sum())) + int((follows.sum(axis=1) > 1).sum())
    sq, starts, ends, per = [], [], [], []
    for i, j in pairs:
        s, o = samples[i], objs[j]
        a, b = o["t_fully_visible_us"]
        tr = s.track
        sel = (tr[:, 0] >= a) & (tr[:, 0] <= b)
        if sel.any():
            x, y = _truth_xy(o, tr[sel, 0])
            e2 = (tr[sel, 1] - x) ** 2 + (tr[sel, 2] - y) ** 2
            sq.append(e2)
            rms = float(np.sqrt(e2.mean()))
        else:
            rms = float("nan")
        fv = s.fully_visible_us
        ds = abs(fv[0] - a) if fv else float("nan")
        de = abs(fv[1] - b) if fv else float("nan")
        starts.append(ds)
        ends.append(de)
        per.append(
            {
                "object_id": s.object_id,
                "truth_id": o["id"],
                "label": o.get("label"),
                "rms_px": rms,
                "span_start_error_us": ds,
                "span_end_error_us": de,
            }
        )
    m = len(pairs)
    all_sq = np.concatenate(sq) if sq else np.array([np.nan])
    return TrackingScore(
        truth_objects=n_t,
        found_objects=n_f,
        matched=m,
        recall=m / n_t if n_t else 1.0,
        precision=m / n_f if n_f else 1.0,
        centre_rms_px=float(np.sqrt(np.nanmean(all_sq))),
        identity_switches=switches,
        span_start_error_us=float(np.nanmax(starts)) if starts else float("nan"),
        span_end_error_us=float(np.nanmax(ends)) if ends else float("nan"),
        per_object=per,
    )
