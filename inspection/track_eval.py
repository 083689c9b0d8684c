"""Scoring a tracker's objects against ground truth (the simulator's ``.truth.json``).

A tracked object is matched to the truth object whose track it follows: over
their common time, the median distance between the two centres must be within
``gate_px``. Matching is one-to-one (optimal assignment on that distance). The
figures: recall and precision of objects, centre RMS error over the truth's
fully-visible span, identity switches (a truth object covered by more than one
tracked object, or one tracked object following more than one truth object),
and the error of the fully-visible span's boundaries.

:class:`TrackingScorer` takes the tracked objects one at a time, as the tracker
hands them on, and keeps per object only what the score needs (its distance to
the truth objects it follows, those pairs' centre errors and span errors), so a
front end can score a long recording without keeping its samples.
:func:`score_tracking` is the same for a list.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Iterable, Protocol

import numpy as np
from scipy.optimize import linear_sum_assignment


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


def _truth_xy(tr: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.interp(t, tr[:, 0], tr[:, 1]), np.interp(t, tr[:, 0], tr[:, 2])


def truth_objects(truth: dict, min_visible_us: int = 1000) -> list[dict]:
    """Truth objects fully visible for at least ``min_visible_us`` (those a tracker must find)."""
    return [
        o
        for o in truth["objects"]
        if o.get("t_fully_visible_us") and o["t_fully_visible_us"][1] - o["t_fully_visible_us"][0] >= min_visible_us
    ]


class Tracked(Protocol):
    """What scoring reads of a tracked object: an :class:`ObjectSample` or an :class:`ObjectRecord`."""

    object_id: int
    track: np.ndarray
    fully_visible_us: tuple[int, int] | None


#: Above this many (tracked × truth) cells the assignment is solved per connected group of
#: candidate pairs instead of on one dense matrix (same optimum; a dense one would not fit).
DENSE_CELLS = 4_000_000


@dataclass
class _Pair:
    """A tracked object within the gate of a truth object: what the score needs of the pair."""

    i: int
    j: int
    distance: float
    sq_errors: np.ndarray  # squared centre errors over the truth's fully-visible span
    rms_px: float
    span_start_error_us: float
    span_end_error_us: float


class TrackingScorer:
    """Scores tracked objects against ground truth as they arrive, keeping no events or tracks.

    Parameters
    ----------
    truth : dict
        The ``.truth.json`` dict.
    gate_px : float
        A tracked object follows a truth object when the median centre distance
        over their common time is within this.
    min_visible_us : int
        Truth objects fully visible for less than this are not counted (see :func:`truth_objects`).

    Notes
    -----
    :meth:`add` reads the object's track once. Kept per object: its id and the
    pairs it forms with truth objects within the gate (a few hundred bytes each),
    so memory grows with the number of objects, not with their events.
    """

    def __init__(self, truth: dict | None, gate_px: float = 10.0, min_visible_us: int = 1000):
        self.gate_px = float(gate_px)
        #: The truth objects to find, in truth order (the ``j`` of :meth:`matches`).
        self.objects: list[dict] = truth_objects(truth, min_visible_us) if truth is not None else []
        self._set_objects(self.objects)

    @classmethod
    def for_objects(cls, objs: list[dict], gate_px: float = 10.0) -> TrackingScorer:
        """A scorer over these truth objects as they are (no visibility filter)."""
        scorer = cls(None, gate_px)
        scorer._set_objects(list(objs))
        return scorer

    def _set_objects(self, objs: list[dict]) -> None:
        self.objects = objs
        self._truth_tracks = [np.asarray(o["track"], dtype=np.float64) for o in objs]
        self._truth_lo = np.array([tr[0, 0] for tr in self._truth_tracks], dtype=np.float64)
        self._truth_hi = np.array([tr[-1, 0] for tr in self._truth_tracks], dtype=np.float64)
        self.object_ids: list[int] = []
        self._pairs: list[_Pair] = []
        self._follows_per_truth = np.zeros(len(objs), dtype=np.int64)
        self._multi_followers = 0

    def __len__(self) -> int:
        """Tracked objects added so far."""
        return len(self.object_ids)

    def _distance(self, tr: np.ndarray, j: int) -> float:
        """Median centre distance over the common time, inf when they never coexist."""
        ttr = self._truth_tracks[j]
        lo, hi = max(tr[0, 0], ttr[0, 0]), min(tr[-1, 0], ttr[-1, 0])
        sel = (tr[:, 0] >= lo) & (tr[:, 0] <= hi)
        if hi <= lo or sel.sum() < 2:
            return np.inf
        x, y = _truth_xy(ttr, tr[sel, 0])
        return float(np.median(np.hypot(tr[sel, 1] - x, tr[sel, 2] - y)))

    def add(self, obj: Tracked) -> int:
        """Take one tracked object; return its index (the order of :meth:`add` calls)."""
        i = len(self.object_ids)
        self.object_ids.append(int(obj.object_id))
        tr = np.asarray(obj.track, dtype=np.float64).reshape(-1, 5)
        if tr.shape[0] == 0 or not len(self.objects):
            return i
        # only truth objects whose time overlaps can be followed (the distance is inf otherwise)
        near = np.flatnonzero((self._truth_hi > tr[0, 0]) & (self._truth_lo < tr[-1, 0]))
        followed = 0
        for j in near:
            j = int(j)
            d = self._distance(tr, j)
            if not d <= self.gate_px:
                continue
            followed += 1
            self._follows_per_truth[j] += 1
            o = self.objects[j]
            a, b = o["t_fully_visible_us"]
            sel = (tr[:, 0] >= a) & (tr[:, 0] <= b)
            if sel.any():
                x, y = _truth_xy(self._truth_tracks[j], tr[sel, 0])
                e2 = (tr[sel, 1] - x) ** 2 + (tr[sel, 2] - y) ** 2
                rms = float(np.sqrt(e2.mean()))
            else:
                e2 = np.zeros(0)
                rms = float("nan")
            fv = obj.fully_visible_us
            ds = abs(fv[0] - a) if fv else float("nan")
            de = abs(fv[1] - b) if fv else float("nan")
            self._pairs.append(_Pair(i, j, d, e2, rms, ds, de))
        if followed > 1:
            self._multi_followers += 1
        return i

    def matches(self) -> list[tuple[int, int]]:
        """One-to-one matching, ``[(object index, truth index)]`` sorted by object index.

        The assignment minimises first the number of unmatched objects, then the summed
        distance (``linear_sum_assignment`` with a prohibitive cost outside the gate).
        """
        n, m = len(self.object_ids), len(self.objects)
        if not self._pairs or not n or not m:
            return []
        if n * m <= DENSE_CELLS:
            cost = np.full((n, m), 1e9)
            for q in self._pairs:
                cost[q.i, q.j] = q.distance
            return _assign(cost)
        return _assign_sparse(self._pairs, n, m)

    def distances(self) -> dict[tuple[int, int], float]:
        """Distance of every (object index, truth index) pair within the gate."""
        return {(q.i, q.j): q.distance for q in self._pairs}

    def score(self) -> TrackingScore:
        """The figures over everything added so far."""
        n_t, n_f = len(self.objects), len(self.object_ids)
        pairs = self.matches()
        # identity switches: extra tracked objects following an already matched truth object,
        # or a tracked object following two truth objects
        switches = int(np.clip(self._follows_per_truth - 1, 0, None).sum()) + self._multi_followers
        by_key = {(q.i, q.j): q for q in self._pairs}
        sq, starts, ends, per = [], [], [], []
        for i, j in pairs:
            q = by_key[(i, j)]
            o = self.objects[j]
            if len(q.sq_errors):
                sq.append(q.sq_errors)
            starts.append(q.span_start_error_us)
            ends.append(q.span_end_error_us)
            per.append(
                {
                    "object_id": self.object_ids[i],
                    "truth_id": o["id"],
                    "label": o.get("label"),
                    "rms_px": q.rms_px,
                    "span_start_error_us": q.span_start_error_us,
                    "span_end_error_us": q.span_end_error_us,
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


def _assign(cost: np.ndarray) -> list[tuple[int, int]]:
    r, c = linear_sum_assignment(cost)
    return [(int(i), int(j)) for i, j in zip(r, c) if cost[i, j] < 1e9]


def _assign_sparse(pairs: list[_Pair], n: int, m: int) -> list[tuple[int, int]]:
    """The assignment solved per connected group of candidate pairs (groups are independent)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rows = np.array([q.i for q in pairs])
    cols = np.array([q.j for q in pairs])
    graph = coo_matrix((np.ones(len(pairs)), (rows, n + cols)), shape=(n + m, n + m))
    _, comp = connected_components(graph, directed=False)
    out: list[tuple[int, int]] = []
    group_of_pair = comp[rows]
    order = np.argsort(group_of_pair, kind="stable")
    bounds = np.flatnonzero(np.diff(group_of_pair[order])) + 1
    for chunk in np.split(order, bounds):
        ri = np.unique(rows[chunk])
        cj = np.unique(cols[chunk])
        cost = np.full((len(ri), len(cj)), 1e9)
        cost[np.searchsorted(ri, rows[chunk]), np.searchsorted(cj, cols[chunk])] = [pairs[k].distance for k in chunk]
        out.extend((int(ri[a]), int(cj[b])) for a, b in _assign(cost))
    return sorted(out)


def match_to_truth(samples: Iterable[Tracked], objs: list[dict], gate_px: float = 10.0):
    """One-to-one matching of tracked objects to truth objects: (pairs [(i, j)], distance matrix).

    Kept for callers that hold all their objects; :class:`TrackingScorer` matches without
    holding them (``objs`` here are the truth objects to match, e.g. from :func:`truth_objects`).
    """
    scorer = TrackingScorer.for_objects(objs, gate_px)
    for s in samples:
        scorer.add(s)
    d = np.full((len(scorer), len(objs)), np.inf)
    for (i, j), dist in scorer.distances().items():
        d[i, j] = dist
    return scorer.matches(), d


def score_tracking(
    samples: Iterable[Tracked], truth: dict, gate_px: float = 10.0, min_visible_us: int = 1000
) -> TrackingScore:
    """Compare tracked ``samples`` (or :class:`ObjectRecord`\\ s) with ``truth`` (the ``.truth.json`` dict).

    Only truth objects that were fully visible for at least ``min_visible_us``
    count as objects to find (an object that only grazes the sensor's edge has
    no full ROI to cut). Records score like their samples as long as their track
    was not decimated; score streams with :class:`TrackingScorer` instead.
    """
    scorer = TrackingScorer(truth, gate_px, min_visible_us)
    for s in samples:
        scorer.add(s)
    return scorer.score()
