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
the log received a few milliseconds before (still in cache), the CBW contrast
curve is extended over the windows whose events are all placed
(:class:`~evsort.plugins.windows.incremental.CurveBuilder`), and the frames within
the fixed nodes are cropped. At hand-off only the last ``lag_us`` or so remain:
the nodes after the fixed ones are smoothed back from the hand-off state, their
events placed, the last frames cropped and the curve's last windows counted.

The sample equals :func:`.samples.build_sample` given the lagged nodes (fixed then
tail) and all the track's events in one call: an event's place depends only on its
own time and the nodes around it (tests/plugins/tracking/test_lagged.py checks
both against numpy definitions).
"""

from __future__ import annotations

import numba
import numpy as np

from evsort.inspection.numba_cache import drop_stale_cache
from evsort.plugins.windows.incremental import CurveBuilder

from . import _table, samples
from ._table import ALIVE, H_CNT, H_OFF, H_T, HANDOFF, UID
from .samples import SPAN_RESOLUTION_US, _longest_visible_run, crop_frames, place_into

__all__ = ["LaggedTrack", "advance_kernel", "live_uids"]

#: Status of :func:`advance_kernel`: done, or the node or event buffers too small (the size needed: ``c[C_NEED]``).
DONE, NODES_FULL, EVENTS_FULL = 0, 1, 2
#: The counters of :func:`advance_kernel` (``c``): fixed rows, placement nodes, rows placed, events placed, the size
#: a full buffer needs, the time before which every event is placed, whether the fixed track has a fully-visible
#: span and where it starts.
C_FIXED, C_KEPT, C_ROWS, C_EVENTS, C_NEED, C_PLACED_TO, C_HAS_SPAN, C_SPAN_START = range(8)
#: ``c[C_PLACED_TO]`` when every logged event segment is placed.
ALL_PLACED = 2**62


@numba.njit(cache=True, nogil=True)
def advance_kernel(hist, hn, uid, lt, lx, ly, lp, t_fix, everything, order, q, roi, width, height, ts, states, nodes,
                   ot, ou, ov, op, c):
    """Fix track ``uid``'s history rows up to time ``t_fix`` and place the event segments they cover.

    The rows after the last fixed one (``c[C_FIXED]``) up to ``t_fix`` get their RTS state smoothed back from the
    newest row (:func:`._table.smooth_rows` of those rows onwards) into ``ts``/``states``; those with a strictly
    later time than the row before also become placement nodes (``nodes``: rows tt, cx, cy; as
    :func:`.samples.track_nodes` keeps them). Then the event segments from ``c[C_ROWS]`` on whose events all lie
    within the nodes (all of them with ``everything``) are placed in the ROI into ``ot, ou, ov, op`` from
    ``c[C_EVENTS]`` (:func:`.samples.place_into`). Returns :data:`DONE`, or :data:`NODES_FULL` / :data:`EVENTS_FULL`
    with the size needed in ``c[C_NEED]`` (what was done before stays done: grow that buffer and call again).
    """
    rows = _table.track_rows(hist, hn, uid)
    nr = rows.shape[0]
    fixed = c[C_FIXED]
    k1 = fixed
    while k1 < nr and hist[rows[k1], H_T] <= t_fix:
        k1 += 1
    if k1 > ts.shape[0]:
        c[C_NEED] = k1
        return NODES_FULL
    kept = c[C_KEPT]
    if k1 > fixed:
        sts, sst = _table.smooth_rows(hist, rows[fixed:], order, q)
        for i in range(k1 - fixed):
            r = fixed + i
            ts[r] = sts[i]
            for a in range(2):
                for j in range(3):
                    states[r, a, j] = sst[i, a, j]
            if r == 0 or ts[r] - ts[r - 1] > 0:
                nodes[0, kept] = ts[r]
                nodes[1, kept] = states[r, 0, 0]
                nodes[2, kept] = states[r, 1, 0]
                kept += 1
        c[C_FIXED] = k1
        c[C_KEPT] = kept
    c[C_PLACED_TO] = ALL_PLACED
    if kept == 0:
        return DONE
    tt, cx, cy = nodes[0, :kept], nodes[1, :kept], nodes[2, :kept]
    # the segments whose last event lies within the nodes (segments are in time order)
    first = c[C_ROWS]
    upto = first
    need = c[C_EVENTS]
    while upto < nr:
        cnt = np.int64(hist[rows[upto], H_CNT])
        if cnt:
            off = np.int64(hist[rows[upto], H_OFF])
            if not everything and float(lt[off + cnt - 1]) > tt[kept - 1]:
                c[C_PLACED_TO] = lt[off]
                break
            need += cnt
        upto += 1
    if need > ot.shape[0]:
        c[C_NEED] = need
        return EVENTS_FULL
    m = upto - first
    starts = np.empty(m, np.int64)
    counts = np.empty(m, np.int64)
    for k in range(m):
        starts[k] = np.int64(hist[rows[first + k], H_OFF])
        counts[k] = np.int64(hist[rows[first + k], H_CNT])
    c[C_EVENTS] = place_into(lt, lx, ly, lp, starts, counts, tt, cx, cy, roi, ot, ou, ov, op, c[C_EVENTS])
    c[C_ROWS] = upto
    k0, _ = _longest_visible_run(tt, cx, cy, roi, width, height, float(SPAN_RESOLUTION_US))
    c[C_HAS_SPAN] = 1 if k0 >= 0 else 0
    c[C_SPAN_START] = np.int64(round(tt[0] + k0 * SPAN_RESOLUTION_US)) if k0 >= 0 else 0
    return DONE


@numba.njit(cache=True, nogil=True)
def live_uids(T):
    """The uids of the track table's live tracks not handed off yet (slot order): one call instead of the half
    dozen numpy steps of the mask, which cost ~40 µs an update on the shared host."""
    out = np.empty(T.shape[0], np.int64)
    n = 0
    for k in range(T.shape[0]):
        if T[k, ALIVE] != 0 and T[k, HANDOFF] == 0:
            out[n] = np.int64(T[k, UID])
            n += 1
    return out[:n]


# advance_kernel reads the history layout of _table.py and embeds samples.py's kernels; live_uids its track table
drop_stale_cache([advance_kernel, live_uids], [_table.__file__, samples.__file__])


def _grown(a: np.ndarray, need: int, keep: int, axis: int = 0, factor: int = 2) -> np.ndarray:
    """``a`` with room for ``need`` entries along ``axis`` (at least ``factor`` times as long), its first ``keep``
    kept."""
    size = max(int(need), factor * a.shape[axis])
    shape = list(a.shape)
    shape[axis] = size
    out = np.empty(tuple(shape), a.dtype)
    cut = (slice(None),) * axis + (slice(0, keep),)
    out[cut] = a[cut]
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
        self.c = np.zeros(8, np.int64)
        self.ts = np.empty(512)  # a demo track has up to ~200 history rows: no growth
        self.states = np.empty((512, 2, 3))
        self.nodes = np.empty((3, 512))  # tt, cx, cy of the fixed nodes with strictly increasing time
        # a demo object has up to ~170k events (0.85 MB of buffers at 64k): most tracks grow them once at most (a
        # growth is a copy and a second kernel call)
        self.events = (np.empty(65536, np.int64), np.empty(65536, np.uint16), np.empty(65536, np.uint16),
                       np.empty(65536, np.int8))
        self.frames_seen = 0  # frames of the track's list cropped so far
        self.crops: list = []  # their crops (Frames), in order

    @property
    def fixed(self) -> int:
        """History rows whose state is fixed."""
        return int(self.c[C_FIXED])

    @property
    def kept(self) -> int:
        """Fixed nodes that are placement nodes."""
        return int(self.c[C_KEPT])

    @property
    def n(self) -> int:
        """Events placed."""
        return int(self.c[C_EVENTS])

    def _run(self, hist, hn, log, t_fix: float, everything: bool) -> None:
        c = self.c
        while True:
            status = advance_kernel(hist, hn, float(self.uid), *log, float(t_fix), everything, self.order, self.q,
                                    self.roi, *self.sensor, self.ts, self.states, self.nodes, *self.events, c)
            if status == DONE:
                return
            need = int(c[C_NEED])
            if status == NODES_FULL:
                f = self.fixed
                self.ts = _grown(self.ts, need, f)
                self.states = _grown(self.states, need, f)
                self.nodes = _grown(self.nodes, need, self.kept, axis=1)
            else:
                # 4x: an object's events grow with its time in view, so doubling meant a copy and a repeated
                # kernel call every few updates
                self.events = tuple(_grown(a, need, self.n, factor=4) for a in self.events)

    def placed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The events placed so far (``t, x, y, p``; x/y in the ROI)."""
        n = self.n
        return tuple(a[:n] for a in self.events)

    def advance(self, hist: np.ndarray, hn: int, log, t_now: int) -> None:
        """Fix the nodes at least ``lag_us`` old at ``t_now``, place the segments they cover, extend the curve.

        ``log`` is the tracker's event log (``t, x, y, p`` columns).
        """
        self._run(hist, hn, log, t_now - self.lag_us, False)
        c = self.c
        if self.curve is not None and c[C_KEPT]:
            # every event before the first one not placed is placed (later packets' events are at or after t_now)
            placed_to = min(int(c[C_PLACED_TO]), int(t_now))
            origin = int(c[C_SPAN_START]) if c[C_HAS_SPAN] else None
            if self.curve.would_count(origin, placed_to):  # most updates count no window: no slices made for them
                self.curve.extend(*self.placed(), origin, placed_to)

    def crop(self, frames: list) -> None:
        """Crop the frames of the track's list (``(t, image)`` in time order) that lie within the fixed nodes.

        A frame's corner depends only on the nodes around its time (:func:`.samples.crop_frames`), so these crops
        equal the sample's crops of the same frames.
        """
        kept = self.kept
        if not kept or self.frames_seen >= len(frames):
            return
        t_fixed = self.nodes[0, kept - 1]
        upto = self.frames_seen
        while upto < len(frames) and frames[upto][0] <= t_fixed:
            upto += 1
        if upto > self.frames_seen:
            tt, cx, cy = self.nodes[:, :kept]
            got = crop_frames(frames[self.frames_seen : upto], tt, cx, cy, self.roi)
            if got is not None:
                self.crops.append(got)
            self.frames_seen = upto

    def finish(self, hist: np.ndarray, rows: np.ndarray, log) -> tuple[np.ndarray, np.ndarray]:
        """The track's lagged node states (fixed, then the rest smoothed back from the newest row) with every
        event segment placed; returns ``(ts, states)``. ``rows`` are all the track's history rows (their count)."""
        hn = int(rows[-1]) + 1 if rows.shape[0] else 0
        self._run(hist, hn, log, float("inf"), True)
        f = self.fixed
        return self.ts[:f], self.states[:f]
