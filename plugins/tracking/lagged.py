"""The ``lagged`` ROI placement: each event placed in its ROI once, while the track lives, from a fixed-lag smoother.

The ``smoothed`` placement (:func:`.samples.roi_events_from_log`) places every event
of a sample at hand-off, from the RTS-smoothed track over the whole history: that
work (about a millisecond per demo object, memory-bound) sits in the hand-off
packet, and nothing can be computed on the placed events before. Here a track
node's state is fixed once the node is ``lag_us`` old: at the first update at or
after that time the RTS smoother runs back from the newest filtered state over
the rows not fixed yet (a fixed-lag smoother whose lag is between ``lag_us`` and
``lag_us`` plus the update period), and the node keeps that state for good. The
event segments whose events all lie within the fixed nodes are then placed in the
ROI (the same :func:`.samples.place_into` the smoothed placement uses), on events
the log received a few milliseconds before (still in cache), and the CBW contrast
curve is extended over the windows whose events are all placed
(:class:`~evsort.plugins.windows.incremental.CurveBuilder`). At hand-off only the
last ``lag_us`` or so remain: the nodes after the fixed ones are smoothed back
from the hand-off state, their events placed, and the curve's last windows counted.

The sample equals :func:`.samples.build_sample` given the lagged nodes (fixed then
tail) and all the track's events in one call: an event's place depends only on its
own time and the nodes around it (tests/plugins/tracking/test_lagged.py checks
both against numpy definitions).
"""

from __future__ import annotations

import numpy as np

from evsort.plugins.windows.incremental import CurveBuilder

from . import _table
from ._table import H_CNT, H_OFF, H_T
from .samples import fully_visible_span, place_into

__all__ = ["LaggedTrack"]

_ROW_ADVANCE = 2  # growth factor of the buffers


def _grown(a: np.ndarray, need: int, keep: int) -> np.ndarray:
    """``a`` with room for ``need`` entries (at least doubled), its first ``keep`` kept."""
    if a.shape[0] >= need:
        return a
    out = np.empty((max(need, _ROW_ADVANCE * a.shape[0]),) + a.shape[1:], a.dtype)
    out[:keep] = a[:keep]
    return out


class LaggedTrack:
    """One live track's lagged nodes, its events placed so far and (optionally) its contrast curve.

    Parameters
    ----------
    uid : int
        The track's uid in the history log.
    roi : int
        ROI side.
    sensor : (int, int)
        Sensor width and height (the fully-visible span the curve starts at).
    lag_us : float
        Age at which a node's state is fixed.
    order, q : int, float
        The smoother's model order (2: constant velocity, 3: acceleration) and process noise.
    curve : CurveBuilder, optional
        Extended with the windows whose events are placed.
    """

    def __init__(self, uid: int, roi: int, sensor: tuple[int, int], lag_us: float, order: int, q: float,
                 curve: CurveBuilder | None = None):
        self.uid, self.roi, self.sensor = int(uid), int(roi), (int(sensor[0]), int(sensor[1]))
        self.lag_us, self.order, self.q = float(lag_us), int(order), float(q)
        self.curve = curve
        self.fixed = 0  # history rows whose state is fixed
        self.ts = np.empty(64)
        self.states = np.empty((64, 2, 3))
        self.kept = 0  # fixed nodes with strictly increasing time: the placement's nodes
        self.nodes = np.empty((3, 64))  # tt, cx, cy
        self.placed_rows = 0  # history rows whose event segments are placed
        self.n = 0  # events placed
        self.events = (np.empty(0, np.int64), np.empty(0, np.uint16), np.empty(0, np.uint16), np.empty(0, np.int8))

    def _fix(self, ts: np.ndarray, states: np.ndarray) -> None:
        """Append fixed node states (time order) and their placement nodes."""
        m = ts.shape[0]
        f = self.fixed
        self.ts = _grown(self.ts, f + m, f)
        self.states = _grown(self.states, f + m, f)
        self.ts[f : f + m] = ts
        self.states[f : f + m] = states
        prev = self.ts[f - 1] if f else -np.inf
        keep = np.diff(ts, prepend=prev) > 0  # as track_nodes: a node whose time does not rise is dropped
        if f == 0:
            keep[0] = True
        k = int(keep.sum())
        if self.nodes.shape[1] < self.kept + k:
            grown = np.empty((3, max(self.kept + k, 2 * self.nodes.shape[1])))
            grown[:, : self.kept] = self.nodes[:, : self.kept]
            self.nodes = grown
        at = slice(self.kept, self.kept + k)
        self.nodes[0, at] = ts[keep]
        self.nodes[1, at] = states[keep, 0, 0]
        self.nodes[2, at] = states[keep, 1, 0]
        self.kept += k
        self.fixed = f + m

    def _place(self, hist, rows, log, tt, cx, cy, upto: int) -> None:
        """Place the event segments of rows ``placed_rows … upto - 1`` with the nodes ``tt, cx, cy``."""
        if upto <= self.placed_rows:
            return
        part = rows[self.placed_rows : upto]
        starts = hist[part, H_OFF].astype(np.int64)
        counts = hist[part, H_CNT].astype(np.int64)
        need = self.n + int(counts.sum())
        if self.events[0].shape[0] < need:
            self.events = tuple(_grown(a, need, self.n) for a in self.events)
        lt, lx, ly, lp = log
        self.n = int(place_into(lt, lx, ly, lp, starts, counts, tt, cx, cy, self.roi, *self.events, self.n))
        self.placed_rows = upto

    def placed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The events placed so far (``t, x, y, p``; x/y in the ROI)."""
        return tuple(a[: self.n] for a in self.events)

    def advance(self, hist: np.ndarray, hn: int, log, t_now: int) -> None:
        """Fix the nodes at least ``lag_us`` old at ``t_now``, place the segments they cover, extend the curve.

        ``log`` is the tracker's event log (``t, x, y, p`` columns).
        """
        rows = _table.track_rows(hist, hn, float(self.uid))
        if rows.shape[0] <= self.fixed:
            return
        times = hist[rows, H_T]
        k1 = int(np.searchsorted(times, t_now - self.lag_us, side="right"))
        if k1 > self.fixed:
            ts, states = _table.smooth_rows(hist, rows[self.fixed :], self.order, self.q)
            self._fix(ts[: k1 - self.fixed], states[: k1 - self.fixed])
        if self.kept == 0:
            return
        tt, cx, cy = self.nodes[:, : self.kept]
        # segments whose last event lies within the fixed nodes (segments are in time order)
        lt = log[0]
        upto = self.placed_rows
        t_placed = t_now  # every event of the track before this is placed (later packets: at or after t_now)
        while upto < rows.shape[0]:
            c = int(hist[rows[upto], H_CNT])
            if c:
                off = int(hist[rows[upto], H_OFF])
                if float(lt[off + c - 1]) > tt[-1]:
                    t_placed = int(lt[off])
                    break
            upto += 1
        self._place(hist, rows, log, tt, cx, cy, upto)
        if self.curve is not None:
            span = fully_visible_span(tt, cx, cy, self.roi, *self.sensor)
            self.curve.extend(*self.placed(), None if span is None else span[0], t_placed)

    def finish(self, hist: np.ndarray, rows: np.ndarray, log) -> tuple[np.ndarray, np.ndarray]:
        """The track's lagged node states (fixed, then the rest smoothed back from the newest row) with every
        event segment of ``rows`` placed; returns ``(ts, states)``. ``rows`` are all the track's history rows."""
        if rows.shape[0] > self.fixed:
            ts, states = _table.smooth_rows(hist, rows[self.fixed :], self.order, self.q)
            self._fix(ts, states)
        ts, states = self.ts[: self.fixed], self.states[: self.fixed]
        if self.kept:
            tt, cx, cy = self.nodes[:, : self.kept]
            self._place(hist, rows, log, tt, cx, cy, rows.shape[0])
        return ts, states
