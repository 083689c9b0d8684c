"""Numba kernels holding the mean-shift tracker's state: the track table and its logs.

All per-packet work — prediction, assignment, Kalman steps, track birth and
death, and handing events to the tracks — runs in these kernels over a fixed
table of track slots, so the Python side does one call per packet.

Track table ``T`` (slots × ``NCOL`` float64): flags, ids, times, the Kalman
state ``s`` (2 axes × 3) and covariance ``P`` (2 × 3 × 3); constant velocity uses
the leading 2 × 2 of each. The history log keeps ``(uid, t, s, P)`` per step for
the smoother, plus where that step's ROI events lie in the event log
(offset, count): a finished track's events are read from its own segments, not
found by scanning the whole log. Both logs are compacted when tracks end (or
are handed off), so memory follows the live tracks. Every row layout (table,
history, track events, parameters) is declared once below as a
:class:`~evsort.inspection.layout.Layout`; the index constants are unpacked from it.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from evsort.inspection.numba_cache import cached_kernels, drop_stale_cache

from . import _density, _layout, _split
from ._density import detect
from ._layout import (  # the parameter vector (PARAMS) is declared there: detection reads it too
    PCHORD,
    PCOAST,
    PCONF,
    PEXT,
    PGATE,
    PH,
    PHALF,
    PHANDOFF,
    PMARGIN,
    PMINEV,
    PMINLIFE,
    POBJPX,
    PORDER,
    POUTLINE,
    PQ,
    PR,
    PSPAN,
    PSPLIT,
    PVSTD,
    PVX0,
    PVY0,
    PW,
    Layout,
    Measurements,
    PixelBox,
)
from ._split import partition_touching, split_clusters

#: Track table: one row per slot. The state holds 2 axes × (position, velocity, acceleration), the
#: covariance 2 axes × 3 × 3 (constant velocity uses the leading 2 × 2). ``hrow`` is the history row
#: of the slot's latest step (where its events of this packet are recorded); ``fv_seen`` is 1 once
#: the ROI was wholly on the sensor; ``handoff`` the time the sample was handed on (0: not yet);
#: ``half`` the half sides (x, y) of the object's last measured extent (0: none), ``half_max`` the
#: largest it measured so far (at most half of ``object_px`` when that is set): a neighbour that
#: takes part of the object in one packet must not shrink the box it is looked for in next; ``shape`` the
#: object's outline ellipse (xx, xy, yy of its matrix, 0: none; ``_split.partition_touching`` keeps it).
TRACK = Layout(
    "track table",
    (
        "alive",
        "uid",
        "oid",
        "hits",
        "tf",
        "last_hit",
        "t_first",
        "t_prev",
        "x_prev",
        "y_prev",
        ("state", 6),
        ("cov", 18),
        "hrow",
        "fv_seen",
        "handoff",
        ("half", 2),
        ("half_max", 2),
        ("shape", 3),
    ),
)
(
    ALIVE,
    UID,
    OID,
    HITS,
    TF,
    LAST_HIT,
    T_FIRST,
    T_PREV,
    X_PREV,
    Y_PREV,
    STATE,
    COV,
    HROW,
    FV_SEEN,
    HANDOFF,
    HALF,
    HALF_MAX,
    SHAPE,
) = TRACK.offsets()
TRACK.verify(globals())
NCOL = TRACK.size

#: History log: one row per track step, for the smoother and the sample: the step's time, filtered
#: state and covariance (as in the track table), and the segment of the event log (offset, count)
#: holding the events its packet gave the track.
HISTORY = Layout("history log", ("uid", "t", ("state", 6), ("cov", 18), "off", "cnt"))
H_UID, H_T, H_STATE, H_COV, H_OFF, H_CNT = HISTORY.offsets()
HISTORY.verify(globals(), "H_")
HCOL = HISTORY.size

#: What happened to a track during a packet (rows of ``ended``): its uid, object id, ``kind`` —
#: :data:`DROPPED` (ended, no sample), :data:`EMIT` (ended, sample now), :data:`HANDOFF_NOW` (sample
#: now, the track lives on), :data:`GONE` (ended after its hand-off: last update) — and its filtered
#: state then (the slot may be reused by a birth in the same packet).
EVENT = Layout("track event", ("uid", "oid", "kind", "t", ("state", 6), ("cov", 18)))
E_UID, E_OID, E_KIND, E_T, E_STATE, E_COV = EVENT.offsets()
EVENT.verify(globals(), "E_")
DROPPED, EMIT, HANDOFF_NOW, GONE = range(4)


@numba.njit(cache=True, nogil=True)
def _fq(order, dt, q, F, Q):
    for i in range(3):
        for j in range(3):
            F[i, j] = 1.0 if i == j else 0.0
            Q[i, j] = 0.0
    F[0, 1] = dt
    if order == 2:
        Q[0, 0] = q * dt**3 / 3
        Q[0, 1] = Q[1, 0] = q * dt**2 / 2
        Q[1, 1] = q * dt
    else:
        F[0, 2] = dt * dt / 2
        F[1, 2] = dt
        Q[0, 0] = q * dt**5 / 20
        Q[0, 1] = Q[1, 0] = q * dt**4 / 8
        Q[0, 2] = Q[2, 0] = q * dt**3 / 6
        Q[1, 1] = q * dt**3 / 3
        Q[1, 2] = Q[2, 1] = q * dt**2 / 2
        Q[2, 2] = q * dt


@numba.njit(cache=True, nogil=True)
def _predict_row(T, k, order, dt, q, F, Q):
    """Kalman prediction of slot ``k`` by ``dt`` ms (``F``, ``Q`` from :func:`_fq`), in place.

    Both models' ``F`` is upper triangular, so ``F s``, ``F P`` and ``(F P) Fᵀ``
    can overwrite their inputs element by element in the order used here
    (each entry only needs entries not yet overwritten) — no temporaries.
    """
    d = order
    for a in range(2):
        s = STATE + 3 * a
        for i in range(d):  # s <- F s
            acc = 0.0
            for j in range(i, d):
                acc += F[i, j] * T[k, s + j]
            T[k, s + i] = acc
        base = COV + 9 * a
        for i in range(d):  # P <- F P
            for j in range(d):
                acc = 0.0
                for m in range(i, d):
                    acc += F[i, m] * T[k, base + 3 * m + j]
                T[k, base + 3 * i + j] = acc
        for i in range(d):  # P <- P Fᵀ + Q
            for j in range(d):
                acc = 0.0
                for m in range(j, d):
                    acc += T[k, base + 3 * i + m] * F[j, m]
                T[k, base + 3 * i + j] = acc + Q[i, j]


@numba.njit(cache=True, nogil=True)
def _update_row(T, k, order, zx, zy, r):
    """Kalman update of slot ``k`` with the measured centre ``(zx, zy)`` (variance ``r``), in place.

    Rows are updated last to first: row ``i`` needs its own gain ``P[i, 0] / S``
    and the first row, which therefore changes last — no temporaries.
    """
    d = order
    for a in range(2):
        z = zx if a == 0 else zy
        base = COV + 9 * a
        S = T[k, base] + r
        innov = z - T[k, STATE + 3 * a]
        for i in range(d - 1, -1, -1):
            K = T[k, base + 3 * i] / S
            T[k, STATE + 3 * a + i] += K * innov
            for j in range(d):
                T[k, base + 3 * i + j] -= K * T[k, base + j]


@numba.njit(cache=True, nogil=True)
def _log(T, k, t, hist, hn):
    """Append slot ``k``'s state at ``t`` to the history (with an empty event segment); return the new length."""
    hist[hn, H_UID] = T[k, UID]
    hist[hn, H_T] = t
    for i in range(24):
        hist[hn, H_STATE + i] = T[k, STATE + i]
    hist[hn, H_OFF] = 0.0
    hist[hn, H_CNT] = 0.0
    T[k, HROW] = hn
    return hn + 1


@numba.njit(cache=True, nogil=True)
def _birth(T, k, uid, oid, t, z, t_start, P):
    """Start track ``uid`` (object id ``oid``, 0: tentative) in slot ``k`` at the measured centre ``z`` at ``t``.

    The velocity starts at the configured initial velocity and spread (``P`` is the :data:`PARAMS` vector).
    """
    zx = z[0]
    zy = z[1]
    r = P[PR]
    vstd = P[PVSTD]
    for c in range(NCOL):
        T[k, c] = 0.0
    T[k, ALIVE] = 1.0
    T[k, UID] = uid
    T[k, OID] = oid
    T[k, HITS] = 1.0
    T[k, TF] = t
    T[k, LAST_HIT] = t
    T[k, T_FIRST] = t
    T[k, T_PREV] = t_start
    T[k, X_PREV] = zx
    T[k, Y_PREV] = zy
    T[k, STATE + 0] = zx
    T[k, STATE + 1] = P[PVX0]
    T[k, STATE + 3] = zy
    T[k, STATE + 4] = P[PVY0]
    for a in range(2):
        T[k, COV + 9 * a + 0] = r
        T[k, COV + 9 * a + 4] = vstd * vstd
        T[k, COV + 9 * a + 8] = 0.05 * 0.05


@numba.njit(cache=True, nogil=True)
def _set_half(T, k, half, object_px):
    """Record the measured extent's half sides ``half`` in slot ``k``: the last, and the largest so far (capped at
    ``object_px / 2`` when ``object_px`` > 0)."""
    for a in range(2):
        T[k, HALF + a] = half[a]
        cap = 0.5 * object_px if object_px > 0.0 else math.inf
        T[k, HALF_MAX + a] = min(max(T[k, HALF_MAX + a], half[a]), cap)


@numba.njit(cache=True, nogil=True)
def predicted_centres(T, t_end):
    """Predicted centre of every slot of ``T`` at ``t_end`` (rows of dead slots are NaN)."""
    C = T.shape[0]
    out = np.full((C, 2), np.nan)
    for k in range(C):
        if T[k, ALIVE] == 0:
            continue
        dt = (t_end - T[k, TF]) / 1000.0
        for a in range(2):
            out[k, a] = T[k, STATE + 3 * a] + T[k, STATE + 3 * a + 1] * dt + 0.5 * T[k, STATE + 3 * a + 2] * dt * dt
    return out


#: Geometry shared with the simulator and the data-set cropper: pixel ``x`` has its centre at
#: coordinate ``x``; the ROI of side ``roi`` centred on ``cx`` starts at column ``ceil(cx - roi/2)``
#: (``CORNER_EPS`` keeps a centre exactly on a half pixel stable).
CORNER_EPS = 1e-6


@numba.njit(cache=True, nogil=True)
def roi_on_sensor(cx, cy, half, width, height):
    """Whether the ROI of half side ``half`` centred on ``(cx, cy)`` lies wholly on the sensor."""
    roi = 2.0 * half
    left = math.ceil(cx - half - CORNER_EPS)
    top = math.ceil(cy - half - CORNER_EPS)
    return left >= 0 and left + roi <= width and top >= 0 and top + roi <= height


@numba.njit(cache=True, nogil=True)
def _report(T, k, kind, ended, n_end):
    """Write slot ``k``'s :data:`EVENT` row of ``kind`` at ``ended[n_end]``; return ``n_end + 1``."""
    ended[n_end, E_UID] = T[k, UID]
    ended[n_end, E_OID] = T[k, OID]
    ended[n_end, E_KIND] = kind
    ended[n_end, E_T] = T[k, TF]
    for i in range(24):  # state and covariance, contiguous in both layouts
        ended[n_end, E_STATE + i] = T[k, STATE + i]
    return n_end + 1


@numba.njit(cache=True, nogil=True)
def _check_handoff(T, k, t_end, P, ended, n_end):
    """Mark slot ``k`` handed off (and report it in ``ended``) when its fully-visible span just ended.

    The span is the time the ROI around the filtered centre lies wholly on the
    sensor (with ``P[PSPAN]`` set: the object's own last measured extent); it
    ends at the first packet after it in which it does not. Only
    confirmed objects that lived ``minlife`` are handed off. Returns the new ``n_end``.
    """
    if T[k, HANDOFF] != 0.0 or T[k, OID] == 0 or T[k, HITS] < P[PCONF]:
        return n_end
    inside = roi_on_sensor(T[k, STATE], T[k, STATE + 3], P[PHALF], P[PW], P[PH])
    if P[PSPAN] != 0.0 and T[k, FV_SEEN] != 0.0 and T[k, HALF] > 0.0:
        # once wholly seen (an entering object's extent is cut by the border, so it cannot say), the
        # span lasts while the object's own last measured extent, a pixel more on each side, is on
        # the sensor
        cx = T[k, STATE]
        cy = T[k, STATE + 3]
        hx = T[k, HALF] + 1.0
        hy = T[k, HALF + 1] + 1.0
        inside = cx - hx >= -0.5 and cy - hy >= -0.5 and cx + hx <= P[PW] - 0.5 and cy + hy <= P[PH] - 0.5
    if inside:
        T[k, FV_SEEN] = 1.0
    elif T[k, FV_SEEN] != 0.0 and T[k, LAST_HIT] - T[k, T_FIRST] >= P[PMINLIFE]:
        T[k, HANDOFF] = t_end
        n_end = _report(T, k, HANDOFF_NOW, ended, n_end)
    return n_end


#: A proposed merge may end a track only this young (µs since its first measurement) or still tentative:
#: two established tracks side by side are two objects (at the sensor's edge a coasting track that
#: left takes the front of the object behind it).
MERGE_YOUNG_US = 5000.0


@numba.njit(cache=True, nogil=True)
def _resolve_merged(T, assignment, merges, measured, t_end, ended):
    """Settle the proposed merges (``merged[m] = j``, the merged measurement ``union[m]``); return ``n_end``.

    ``assignment`` is ``(track_meas, meas_used)`` after the nearest-pair
    assignment, changed in place. When tracks took both measurements, the
    older one (earlier ``t_first``) takes the merged measurement and the
    younger ends without a sample (:data:`DROPPED`) — only if the younger is
    tentative or younger than :data:`MERGE_YOUNG_US`; otherwise nothing is
    merged. When one track took either, it takes the merged measurement; when
    none did, only the merged one may start a track. An accepted merge writes
    ``union[m]`` into measurement ``j``. Ended tracks are reported in
    ``ended`` from row 0.
    """
    track_meas, meas_used = assignment
    merged, union = merges
    meas, ages, halves = measured
    n_end = 0
    M = merged.shape[0]
    if M == 0:
        return n_end
    owner = np.full(M, -1, np.int64)
    for k in range(track_meas.shape[0]):
        if track_meas[k] >= 0:
            owner[track_meas[k]] = k
    for m in range(M):
        j = merged[m]
        if j < 0:
            continue
        km = owner[m]
        kj = owner[j]
        keep = km if km >= 0 else kj
        lose = -1
        if km >= 0 and kj >= 0:
            keep, lose = (kj, km) if T[kj, T_FIRST] <= T[km, T_FIRST] else (km, kj)
            if T[lose, OID] > 0 and t_end - T[lose, T_FIRST] > MERGE_YOUNG_US:
                continue  # two established objects
        meas[j, 0] = union[m, 0]
        meas[j, 1] = union[m, 1]
        halves[j, 0] = union[m, 2]
        halves[j, 1] = union[m, 3]
        ages[j] = union[m, 4]
        meas_used[m] = True
        if keep >= 0:
            track_meas[keep] = j
            meas_used[j] = True
        if lose >= 0:
            track_meas[lose] = -1
            T[lose, ALIVE] = 0.0
            n_end = _report(T, lose, GONE if T[lose, HANDOFF] != 0.0 else DROPPED, ended, n_end)
    return n_end


@numba.njit(cache=True, nogil=True)
def step_tracks(state, hi, preds, measured, merges, t_start, t_end, P, hist, hn):
    """Advance every track of ``state`` (:class:`~._layout.TrackTables`) by one packet with its ``measured``
    :class:`~._layout.Measurements`.

    Live tracks occupy slots below ``hi`` only (``preds`` has their predictions);
    births take the lowest free slots. ``P`` is the :data:`PARAMS` vector. ``state.ids`` is ``[next_uid, next_oid,
    dropped]`` (updated in place). What happened to tracks is written to ``state.ended``
    rows (:data:`EVENT`: uid, oid, kind); returns ``(hn, n_ended, hi)`` with ``hi`` bounding the
    live slots afterwards. With ``P[PHANDOFF]`` set, a track is handed off when
    its fully-visible span ends (:func:`_check_handoff`) and lives on without
    logging history or events. Assignment is greedy by distance within ``gate`` —
    nearest pairs first, which is optimal whenever objects are further apart
    than the gate. ``merges`` are the proposed merges of
    :func:`~._split.partition_touching` (``merged[m] = j``: measurements ``m``
    and ``j`` may be one object's two halves, ``union[m]`` that object), settled
    by :func:`_resolve_merged` after the assignment.
    """
    T, ids, ended = state
    meas, ages, halves = measured
    order = int(P[PORDER])
    q = P[PQ]
    r = P[PR]
    gate = P[PGATE]
    confirmations = int(P[PCONF])
    max_coast = P[PCOAST]
    min_life = P[PMINLIFE]
    width = int(P[PW])
    height = int(P[PH])
    half_roi = P[PHALF]
    handoff = P[PHANDOFF] != 0.0
    C = hi
    M = meas.shape[0]
    F = np.zeros((3, 3))
    Q = np.zeros((3, 3))
    # candidate pairs within the gate, nearest first
    npairs = 0
    pd = np.empty(C * M + 1)
    pk = np.empty(C * M + 1, np.int64)
    pm = np.empty(C * M + 1, np.int64)
    for k in range(C):
        if T[k, ALIVE] == 0:
            continue
        for m in range(M):
            dd = math.hypot(preds[k, 0] - meas[m, 0], preds[k, 1] - meas[m, 1])
            if dd <= gate:
                pd[npairs] = dd
                pk[npairs] = k
                pm[npairs] = m
                npairs += 1
    order_idx = np.argsort(pd[:npairs])
    track_meas = np.full(C, -1, np.int64)
    meas_used = np.zeros(M, np.bool_)
    for o in order_idx:
        k = pk[o]
        m = pm[o]
        if track_meas[k] < 0 and not meas_used[m]:
            track_meas[k] = m
            meas_used[m] = True
    n_end = _resolve_merged(T, (track_meas, meas_used), merges, measured, t_end, ended)
    for k in range(C):
        if T[k, ALIVE] == 0:
            continue
        T[k, T_PREV] = T[k, TF]
        T[k, X_PREV] = T[k, STATE]
        T[k, Y_PREV] = T[k, STATE + 3]
        m = track_meas[k]
        if m >= 0:
            t_meas = max(T[k, TF] + 1.0, t_end - ages[m])
            _fq(order, (t_meas - T[k, TF]) / 1000.0, q, F, Q)
            _predict_row(T, k, order, (t_meas - T[k, TF]) / 1000.0, q, F, Q)
            _update_row(T, k, order, meas[m, 0], meas[m, 1], r)
            _set_half(T, k, halves[m], P[POBJPX])
            T[k, TF] = t_meas
            T[k, HITS] += 1.0
            T[k, LAST_HIT] = t_meas
            if T[k, OID] == 0 and T[k, HITS] >= confirmations:
                T[k, OID] = ids[1]
                ids[1] += 1
            if T[k, HANDOFF] == 0.0:
                hn = _log(T, k, t_meas, hist, hn)
            else:
                T[k, HROW] = -1.0  # handed off: no history, no events
            if handoff:
                n_end = _check_handoff(T, k, t_end, P, ended, n_end)
            continue
        confirmed = T[k, HITS] >= confirmations
        px = preds[k, 0]
        py = preds[k, 1]
        outside = px < -half_roi or py < -half_roi or px > width + half_roi or py > height + half_roi
        if not confirmed or t_end - T[k, LAST_HIT] > max_coast or outside:
            T[k, ALIVE] = 0.0
            if T[k, HANDOFF] != 0.0:
                kind = GONE
            elif confirmed and T[k, OID] > 0 and T[k, LAST_HIT] - T[k, T_FIRST] >= min_life:
                kind = EMIT
            else:
                kind = DROPPED
            n_end = _report(T, k, kind, ended, n_end)
            continue
        _fq(order, (t_end - T[k, TF]) / 1000.0, q, F, Q)
        _predict_row(T, k, order, (t_end - T[k, TF]) / 1000.0, q, F, Q)
        T[k, TF] = t_end
        if T[k, HANDOFF] == 0.0:
            hn = _log(T, k, t_end, hist, hn)
        else:
            T[k, HROW] = -1.0
        if handoff:
            n_end = _check_handoff(T, k, t_end, P, ended, n_end)
    # births
    slot = 0
    for m in range(M):
        if meas_used[m]:
            continue
        while slot < T.shape[0] and T[slot, ALIVE] != 0:
            slot += 1
        if slot == T.shape[0]:
            ids[2] += 1  # table full: measurement dropped
            continue
        oid = 0
        if confirmations <= 1:
            oid = ids[1]
            ids[1] += 1
        _birth(T, slot, ids[0], oid, t_end - ages[m], meas[m], t_start, P)
        _set_half(T, slot, halves[m], P[POBJPX])
        ids[0] += 1
        hn = _log(T, slot, t_end - ages[m], hist, hn)
        hi = max(hi, slot + 1)
    return hn, n_end, hi


@numba.njit(cache=True, nogil=True)
def _box_into(ev, box, log, n):
    """Append the events of ``ev`` inside ``box`` (:class:`~._layout.PixelBox`) to ``log`` at ``n``; return the
    new length.

    Both are :class:`~._layout.EventColumns`. Every event is written at the next
    free place and kept only if inside: no branch to mispredict on the
    interleaved events of objects side by side (the log needs room for all of
    them).
    """
    x, y, t, p = ev
    lx, ly, lt, lp = log
    x0, x1, y0, y1 = box
    for i in range(x.shape[0]):
        xi = np.int64(x[i])
        yi = np.int64(y[i])
        lt[n] = t[i]
        lx[n] = x[i]
        ly[n] = y[i]
        lp[n] = p[i]
        n += (xi >= x0) & (xi <= x1) & (yi >= y0) & (yi <= y1)
    return n


@numba.njit(cache=True, nogil=True)
def gather_into(ev, T, half, hist, log, n):
    """Append to the event ``log`` the events of ``ev`` each live track may own during this packet; return the new
    length (both :class:`~._layout.EventColumns`).

    A track takes the events inside the box its ROI (half side ``half``, margin
    included) swept while its centre moved from ``(X_PREV, Y_PREV)`` to the
    current estimate. The exact per-event ROI is applied when the sample is
    built, on the smoothed track, so a box that is a little too large costs
    nothing but log space. Each track's events go into one contiguous segment,
    recorded in the track's history row of this packet (``H_OFF``, ``H_CNT``);
    an event in two boxes is logged for both. Returns -1, writing nothing
    that counts, when the log may be too small: each track needs room for the
    whole packet (grow the log and call again).
    """
    cap = log[0].shape[0]
    m = ev[0].shape[0]
    for k in range(T.shape[0]):
        row = int(T[k, HROW])
        if T[k, ALIVE] == 0 or row < 0:  # dead, or handed off (no history row this packet)
            continue
        if n + m > cap:
            return -1
        # the box in whole pixels (events have integer coordinates)
        x0 = int(math.ceil(min(T[k, X_PREV], T[k, STATE]) - half))
        x1 = int(math.floor(max(T[k, X_PREV], T[k, STATE]) + half))
        y0 = int(math.ceil(min(T[k, Y_PREV], T[k, STATE + 3]) - half))
        y1 = int(math.floor(max(T[k, Y_PREV], T[k, STATE + 3]) + half))
        start = n
        n = _box_into(ev, PixelBox(x0, x1, y0, y1), log, n)
        hist[row, H_OFF] = start
        hist[row, H_CNT] = n - start
    return n


@numba.njit(cache=True, nogil=True)
def compact_logs(hist, hn, alive_uids, lt, lx, ly, lp):
    """Drop the history rows and event segments of tracks that are gone; return the new ``(hn, n_events)``.

    ``alive_uids`` is sorted. Rows keep their order (each track's history stays
    in time order); segments are moved down in order of their offsets, so a
    segment never overwrites one still to be moved.
    """
    na = alive_uids.shape[0]
    kept = 0
    for r in range(hn):
        u = hist[r, H_UID]
        j = np.searchsorted(alive_uids, u)
        if j < na and alive_uids[j] == u:
            if kept != r:
                for c in range(hist.shape[1]):
                    hist[kept, c] = hist[r, c]
            kept += 1
    order = np.argsort(hist[:kept, H_OFF], kind="mergesort")
    n = 0
    for q in range(kept):
        r = order[q]
        a = int(hist[r, H_OFF])
        c = int(hist[r, H_CNT])
        if a != n:
            for i in range(c):
                lt[n + i] = lt[a + i]
                lx[n + i] = lx[a + i]
                ly[n + i] = ly[a + i]
                lp[n + i] = lp[a + i]
        hist[r, H_OFF] = n
        n += c
    return kept, n


@numba.njit(cache=True, nogil=True)
def track_rows(hist, hn, uid):
    """Indices of the history rows of track ``uid`` (in time order)."""
    rows = np.empty(hn, np.int64)
    k = 0
    for r in range(hn):
        if hist[r, H_UID] == uid:
            rows[k] = r
            k += 1
    return rows[:k]


@numba.njit(cache=True, nogil=True)
def _solve_into(A, B, d, X, M):
    """``X = B A⁻¹`` for the leading ``d``×``d`` blocks (``A`` invertible), by Gauss–Jordan with partial pivoting.

    Solves ``Aᵀ Xᵀ = Bᵀ`` on copies in the 3×6 scratch ``M`` (the caller's, so a
    smoothing pass allocates it once, not per step); the smoother's matrices are
    at most 3×3, so this replaces the general ``inv`` and matrix products.
    """
    for i in range(d):
        for j in range(d):
            M[i, j] = A[j, i]  # Aᵀ
            M[i, d + j] = B[j, i]  # Bᵀ
    for c in range(d):
        piv = c
        for r in range(c + 1, d):
            if abs(M[r, c]) > abs(M[piv, c]):
                piv = r
        if piv != c:
            for j in range(2 * d):
                M[c, j], M[piv, j] = M[piv, j], M[c, j]
        inv = 1.0 / M[c, c]
        for j in range(2 * d):
            M[c, j] *= inv
        for r in range(d):
            if r != c and M[r, c] != 0.0:
                f = M[r, c]
                for j in range(2 * d):
                    M[r, j] -= f * M[c, j]
    for i in range(d):
        for j in range(d):
            X[i, j] = M[j, d + i]


@numba.njit(cache=True, nogil=True)
def smooth_rows(hist, rows, order, q):
    """Rauch–Tung–Striebel smoothing of one track's logged filter steps.

    ``rows`` index the track's history rows (time order). Returns the times and
    the smoothed states ``(n, 2, 3)``. Only the smoothed means are needed, and
    they depend on the filtered covariances alone, so the smoothed covariances
    are not computed.
    """
    n = rows.shape[0]
    ts = np.empty(n)
    out = np.zeros((n, 2, 3))
    for i in range(n):
        ts[i] = hist[rows[i], H_T]
        for a in range(2):
            for j in range(3):
                out[i, a, j] = hist[rows[i], H_STATE + 3 * a + j]
    d = order
    F = np.zeros((3, 3))
    Q = np.zeros((3, 3))
    Pk = np.zeros((3, 3))
    PF = np.zeros((3, 3))
    Pp = np.zeros((3, 3))
    G = np.zeros((3, 3))
    sp = np.zeros(3)
    M = np.empty((3, 6))
    for k in range(n - 2, -1, -1):
        dt = (ts[k + 1] - ts[k]) / 1000.0
        _fq(order, dt, q, F, Q)
        r = rows[k]
        for a in range(2):
            for i in range(d):
                for j in range(d):
                    Pk[i, j] = hist[r, H_COV + 9 * a + 3 * i + j]
            # sp = F s_k (filtered state, before smoothing), PF = P_k Fᵀ, Pp = F P_k Fᵀ + Q
            for i in range(d):
                acc = 0.0
                for j in range(d):
                    acc += F[i, j] * hist[r, H_STATE + 3 * a + j]
                sp[i] = acc
            for i in range(d):
                for j in range(d):
                    acc = 0.0
                    for m in range(d):
                        acc += Pk[i, m] * F[j, m]
                    PF[i, j] = acc
            for i in range(d):
                for j in range(d):
                    acc = 0.0
                    for m in range(d):
                        acc += F[i, m] * PF[m, j]
                    Pp[i, j] = acc + Q[i, j]
            _solve_into(Pp, PF, d, G, M)  # gain G = P_k Fᵀ Pp⁻¹
            for i in range(d):
                acc = 0.0
                for j in range(d):
                    acc += G[i, j] * (out[k + 1, a, j] - sp[j])
                out[k, a, i] = hist[r, H_STATE + 3 * a + i] + acc
    return ts, out


@numba.njit(cache=True, nogil=True)
def _live_bound(T, hi):
    """One past the last live slot among the first ``hi``."""
    while hi > 0 and T[hi - 1, ALIVE] == 0:
        hi -= 1
    return hi


@numba.njit(cache=True, nogil=True)
def _mean_motion(T, hi):
    """Mean velocity (vx, vy) of the confirmed tracks among the first ``hi`` slots (zero without any)."""
    out = np.zeros(2)
    n = 0
    for k in range(hi):
        if T[k, ALIVE] != 0 and T[k, OID] > 0:
            out[0] += T[k, STATE + 1]
            out[1] += T[k, STATE + 4]
            n += 1
    if n:
        out /= n
    return out


@numba.njit(cache=True, nogil=True)
def _chord_axis(P, motion):
    """Axis of the silhouette's chords (``_density.extent_centres``): 0 when the confirmed tracks move mostly
    along x, 1 along y; -1 (the extent midpoint) when the centre is not the silhouette's or nothing moves yet."""
    if P[PCHORD] == 0.0 or (motion[0] == 0.0 and motion[1] == 0.0):
        return -1
    return 0 if abs(motion[0]) >= abs(motion[1]) else 1


@numba.njit(cache=True, nogil=True)
def track_packet(ev, t_start, t_end, tables, state, hist, hn, log, ln):
    """One packet through the whole mean-shift tracker in a single call.

    Detection (:func:`~._density.detect`) of the packet's events ``ev``
    (:class:`~._layout.EventColumns`) with the :class:`~._layout.PacketTables`
    ``tables``, the step of the track table in ``state``
    (:class:`~._layout.TrackTables`) and the ROI event hand-out into ``log``;
    ``t_start``/``t_end`` are whole µs, ``hn``/``ln`` the rows in use of the
    history and the event log. Returns ``(hn, n_ended, ln, live)``; ``ln`` is -1
    when the event log was too small for this packet's events (everything else
    is done: grow the log and run :func:`gather_into` again).
    """
    x, y, t, _ = ev
    T = state[0]
    P = tables[0]
    # live tracks sit in the lowest slots (births fill the first free one): every pass over the
    # table stops at the last live slot instead of reading all of it
    hi = _live_bound(T, T.shape[0])
    preds = predicted_centres(T[:hi], float(t_end))
    if x.shape[0] >= P[PMINEV]:
        motion = _mean_motion(T, hi)
        chord_axis = _chord_axis(P, motion)
        measured = detect(x, y, t, t_end, tables, preds, T[:hi, HALF : HALF + 2], chord_axis)
        if P[PSPLIT] != 0.0 and P[POBJPX] > 0.0 and P[PEXT] > 0.0:
            measured = split_clusters(ev, t_end, measured, P[POBJPX], 0.5 * P[PMINEV], P[PEXT], motion, (P[PW], P[PH]))
        if P[PSPLIT] != 0.0 and P[PEXT] > 0.0:
            merges = partition_touching(
                ev,
                t_end,
                measured,
                (preds, T[:hi, HALF_MAX : HALF_MAX + 2], T[:hi, SHAPE : SHAPE + 3]),
                P[PEXT],
                P[POBJPX],
                motion,
                chord_axis,
                P[POUTLINE] != 0.0,
            )
        else:
            merges = (np.full(measured[0].shape[0], -1, np.int64), np.zeros((measured[0].shape[0], _split.UNION)))
    else:
        measured = Measurements(np.empty((0, 2)), np.empty(0), np.empty((0, 2)))
        merges = (np.empty(0, np.int64), np.zeros((0, _split.UNION)))
    hn, n_end, hi = step_tracks(state, hi, preds, measured, merges, float(t_start), float(t_end), P, hist, hn)
    if x.shape[0]:
        ln = gather_into(ev, T[:hi], P[PHALF] + P[PMARGIN], hist, log, ln)
    live = 0
    for k in range(hi):
        if T[k, ALIVE] != 0:
            live += 1
    return hn, n_end, ln, live


@numba.njit(cache=True, nogil=True)
def track_packet_flat(
    x,
    y,
    t,
    p,
    t_start,
    t_end,
    hn,
    ln,
    params,
    time_weights,
    cell_of,
    grid,
    touched,
    table,
    ids,
    ended,
    hist,
    lx,
    ly,
    lt,
    lp,
):
    """:func:`track_packet` with every array a separate argument: the packet's columns, then the two times and the
    rows in use, then the fixed arrays in the field order of :class:`~._layout.PacketTables`,
    :class:`~._layout.TrackTables`, the history and the event log's columns (:class:`~._layout.EventColumns`).

    The same kernel, for the per-packet call from Python: numba's dispatcher types a flat argument list
    about 1 µs faster than the same arrays in tuples (17 arrays: 2.8 against 3.8 µs a call, measured on
    the 2-core EPYC), and ``MeanShiftTracker.process`` makes this call once per packet.
    """
    return track_packet(
        (x, y, t, p),
        t_start,
        t_end,
        (params, time_weights, cell_of, grid, touched),
        (table, ids, ended),
        hist,
        hn,
        (lx, ly, lt, lp),
        ln,
    )


# the kernels here read the parameter constants of _layout.py, and track_packet embeds the
# detection kernels of _density.py (see drop_stale_cache)
drop_stale_cache(cached_kernels(globals()), [_layout.__file__])
drop_stale_cache([track_packet, track_packet_flat], [_density.__file__, _layout.__file__, _split.__file__])
