"""Numba kernels holding the mean-shift tracker's state: the track table and its logs.

All per-packet work — prediction, assignment, Kalman steps, track birth and
death, and handing events to the tracks — runs in these kernels over a fixed
table of track slots, so the Python side does a handful of calls per packet.

Track table ``T`` (slots × ``NCOL`` float64): flags, ids, times, the Kalman
state ``s`` (2 axes × 3) and covariance ``P`` (2 × 3 × 3); constant velocity uses
the leading 2 × 2 of each. The history log keeps ``(uid, t, s, P)`` per step for
the smoother; the event log keeps each live track's ROI events tagged by uid.
Both logs are compacted when tracks end, so memory follows the live tracks.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from evsort.plugins.tracking._density import detect

ALIVE, UID, OID, HITS, TF, LAST_HIT, T_FIRST, T_PREV, X_PREV, Y_PREV = range(10)
S0 = 10  # s[a, i] at S0 + 3a + i
P0 = 16  # P[a, i, j] at P0 + 9a + 3i + j
NCOL = 34
HCOL = 26  # uid, t, s (6), P (18)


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
    """Kalman prediction of slot ``k`` by ``dt`` ms, in place."""
    d = order
    for a in range(2):
        s = np.empty(3)
        for i in range(d):
            acc = 0.0
            for j in range(d):
                acc += F[i, j] * T[k, S0 + 3 * a + j]
            s[i] = acc
        for i in range(d):
            T[k, S0 + 3 * a + i] = s[i]
        FP = np.zeros((3, 3))
        for i in range(d):
            for j in range(d):
                acc = 0.0
                for m in range(d):
                    acc += F[i, m] * T[k, P0 + 9 * a + 3 * m + j]
                FP[i, j] = acc
        for i in range(d):
            for j in range(d):
                acc = 0.0
                for m in range(d):
                    acc += FP[i, m] * F[j, m]
                T[k, P0 + 9 * a + 3 * i + j] = acc + Q[i, j]


@numba.njit(cache=True, nogil=True)
def _update_row(T, k, order, zx, zy, r):
    d = order
    for a in range(2):
        z = zx if a == 0 else zy
        base = P0 + 9 * a
        S = T[k, base] + r
        K = np.empty(3)
        for i in range(d):
            K[i] = T[k, base + 3 * i] / S
        innov = z - T[k, S0 + 3 * a]
        for i in range(d):
            T[k, S0 + 3 * a + i] += K[i] * innov
        row0 = np.empty(3)
        for j in range(d):
            row0[j] = T[k, base + j]
        for i in range(d):
            for j in range(d):
                T[k, base + 3 * i + j] -= K[i] * row0[j]


@numba.njit(cache=True, nogil=True)
def _log(T, k, t, hist, hn):
    hist[hn, 0] = T[k, UID]
    hist[hn, 1] = t
    for i in range(24):
        hist[hn, 2 + i] = T[k, S0 + i]
    return hn + 1


@numba.njit(cache=True, nogil=True)
def _birth(T, k, uid, oid, t, zx, zy, t_start, r, vx0, vy0, vstd):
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
    T[k, S0 + 0] = zx
    T[k, S0 + 1] = vx0
    T[k, S0 + 3] = zy
    T[k, S0 + 4] = vy0
    for a in range(2):
        T[k, P0 + 9 * a + 0] = r
        T[k, P0 + 9 * a + 4] = vstd * vstd
        T[k, P0 + 9 * a + 8] = 0.05 * 0.05


@numba.njit(cache=True, nogil=True)
def predicted_centres(T, t_end):
    """Predicted centre of every slot at ``t_end`` (rows of dead slots are NaN)."""
    C = T.shape[0]
    out = np.full((C, 2), np.nan)
    for k in range(C):
        if T[k, ALIVE] == 0:
            continue
        dt = (t_end - T[k, TF]) / 1000.0
        for a in range(2):
            out[k, a] = T[k, S0 + 3 * a] + T[k, S0 + 3 * a + 1] * dt + 0.5 * T[k, S0 + 3 * a + 2] * dt * dt
    return out


@numba.njit(cache=True, nogil=True)
def step_tracks(T, preds, meas, ages, t_start, t_end, order, q, r, gate, confirmations, max_coast, min_life,
                width, height, half_roi, vx0, vy0, vstd, ids, hist, hn, ended):
    """Advance every track by one packet.

    ``ids`` is ``[next_uid, next_oid, dropped]`` (updated in place). Ended tracks
    are written to ``ended`` rows ``(uid, oid, emit)``; returns ``(hn, n_ended)``.
    Assignment is greedy by distance within ``gate`` — nearest pairs first, which
    is optimal whenever objects are further apart than the gate.
    """
    C = T.shape[0]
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
    n_end = 0
    for k in range(C):
        if T[k, ALIVE] == 0:
            continue
        T[k, T_PREV] = T[k, TF]
        T[k, X_PREV] = T[k, S0]
        T[k, Y_PREV] = T[k, S0 + 3]
        m = track_meas[k]
        if m >= 0:
            t_meas = max(T[k, TF] + 1.0, t_end - ages[m])
            _fq(order, (t_meas - T[k, TF]) / 1000.0, q, F, Q)
            _predict_row(T, k, order, (t_meas - T[k, TF]) / 1000.0, q, F, Q)
            _update_row(T, k, order, meas[m, 0], meas[m, 1], r)
            T[k, TF] = t_meas
            T[k, HITS] += 1.0
            T[k, LAST_HIT] = t_meas
            if T[k, OID] == 0 and T[k, HITS] >= confirmations:
                T[k, OID] = ids[1]
                ids[1] += 1
            hn = _log(T, k, t_meas, hist, hn)
            continue
        confirmed = T[k, HITS] >= confirmations
        px = preds[k, 0]
        py = preds[k, 1]
        outside = px < -half_roi or py < -half_roi or px > width + half_roi or py > height + half_roi
        if not confirmed or t_end - T[k, LAST_HIT] > max_coast or outside:
            T[k, ALIVE] = 0.0
            ended[n_end, 0] = T[k, UID]
            ended[n_end, 1] = T[k, OID]
            ended[n_end, 2] = 1.0 if (confirmed and T[k, OID] > 0 and T[k, LAST_HIT] - T[k, T_FIRST] >= min_life) else 0.0
            n_end += 1
            continue
        _fq(order, (t_end - T[k, TF]) / 1000.0, q, F, Q)
        _predict_row(T, k, order, (t_end - T[k, TF]) / 1000.0, q, F, Q)
        T[k, TF] = t_end
        hn = _log(T, k, t_end, hist, hn)
    # births
    slot = 0
    for m in range(M):
        if meas_used[m]:
            continue
        while slot < C and T[slot, ALIVE] != 0:
            slot += 1
        if slot == C:
            ids[2] += 1  # table full: measurement dropped
            continue
        oid = 0
        if confirmations <= 1:
            oid = ids[1]
            ids[1] += 1
        _birth(T, slot, ids[0], oid, t_end - ages[m], meas[m, 0], meas[m, 1], t_start, r, vx0, vy0, vstd)
        ids[0] += 1
        hn = _log(T, slot, t_end - ages[m], hist, hn)
    return hn, n_end


@numba.njit(cache=True, nogil=True)
def gather_into(x, y, t, p, T, half, lt, lx, ly, lp, lu, n):
    """Append to the event log each event inside a live track's ROI during this packet (tagged by uid).

    One pass over the packet for all tracks; an event inside two ROIs is logged for both.
    """
    C = T.shape[0]
    live = np.empty(C, np.int64)
    nl = 0
    for k in range(C):
        if T[k, ALIVE] != 0:
            live[nl] = k
            nl += 1
    if nl == 0:
        return n
    t0 = np.empty(nl)
    x0 = np.empty(nl)
    y0 = np.empty(nl)
    vx = np.empty(nl)
    vy = np.empty(nl)
    span = np.empty(nl)
    uid = np.empty(nl, np.int64)
    bx0, bx1, by0, by1 = 1e18, -1e18, 1e18, -1e18
    for q in range(nl):
        k = live[q]
        t0[q] = T[k, T_PREV]
        x0[q] = T[k, X_PREV]
        y0[q] = T[k, Y_PREV]
        sp = T[k, TF] - T[k, T_PREV]
        span[q] = max(sp, 0.0)
        vx[q] = (T[k, S0] - x0[q]) / sp if sp > 0 else 0.0
        vy[q] = (T[k, S0 + 3] - y0[q]) / sp if sp > 0 else 0.0
        uid[q] = np.int64(T[k, UID])
        bx0 = min(bx0, min(x0[q], T[k, S0]) - half)
        bx1 = max(bx1, max(x0[q], T[k, S0]) + half)
        by0 = min(by0, min(y0[q], T[k, S0 + 3]) - half)
        by1 = max(by1, max(y0[q], T[k, S0 + 3]) + half)
    for i in range(x.shape[0]):
        xi = float(x[i])
        yi = float(y[i])
        if xi < bx0 or xi > bx1 or yi < by0 or yi > by1:
            continue
        ti = float(t[i])
        for q in range(nl):
            dt = min(max(ti - t0[q], 0.0), span[q])
            if abs(xi - x0[q] - vx[q] * dt) <= half and abs(yi - y0[q] - vy[q] * dt) <= half:
                lt[n] = t[i]
                lx[n] = x[i]
                ly[n] = y[i]
                lp[n] = p[i]
                lu[n] = uid[q]
                n += 1
    return n


@numba.njit(cache=True, nogil=True)
def alive_mask(lu, n, alive_uids):
    """Rows of the log whose uid is among ``alive_uids`` (sorted)."""
    keep = np.zeros(n, np.bool_)
    for i in range(n):
        j = np.searchsorted(alive_uids, lu[i])
        keep[i] = j < alive_uids.shape[0] and alive_uids[j] == lu[i]
    return keep


@numba.njit(cache=True, nogil=True)
def smooth(ts, states, covs, order, q):
    """Rauch–Tung–Striebel smoothing of logged filter states (n, 2, 3) with covariances (n, 2, 3, 3)."""
    n = ts.shape[0]
    out = states.copy()
    Pout = covs.copy()
    F = np.zeros((3, 3))
    Q = np.zeros((3, 3))
    d = order
    for k in range(n - 2, -1, -1):
        dt = (ts[k + 1] - ts[k]) / 1000.0
        _fq(order, dt, q, F, Q)
        Fd = F[:d, :d].copy()
        Qd = Q[:d, :d].copy()
        for a in range(2):
            Pk = covs[k, a, :d, :d].copy()
            sp = Fd @ states[k, a, :d].copy()
            Pp = Fd @ Pk @ Fd.T + Qd
            G = Pk @ Fd.T @ np.linalg.inv(Pp)  # Pp is symmetric positive definite
            out[k, a, :d] = states[k, a, :d] + G @ (out[k + 1, a, :d] - sp)
            Pout[k, a, :d, :d] = Pk + G @ (Pout[k + 1, a, :d, :d] - Pp) @ G.T
    return out


# parameter vector of track_packet (built once per configuration)
(PW, PH, PCELL, PTSCALE, PBW, PBLOCK, PSEEDMIN, PHALF, PMERGE, PRADIUS, PMINEV, PMAXIT, PEXT, PORDER, PQ, PR,
 PGATE, PCONF, PCOAST, PMINLIFE, PVX0, PVY0, PVSTD, PMARGIN) = range(24)
NPARAM = 24


@numba.njit(cache=True, nogil=True)
def track_packet(x, y, t, p, t_start, t_end, T, P, grids_n, grids_f, touched, ids, hist, hn, ended,
                 lt, lx, ly, lp, lu, ln):
    """One packet through the whole mean-shift tracker in a single call.

    Detection (:func:`~._density.detect`), the track table step and the ROI
    event hand-out; returns ``(hn, n_ended, ln, live)``.
    """
    preds = predicted_centres(T, t_end)
    if x.shape[0] >= P[PMINEV]:
        meas, ages = detect(x, y, t, t_end, grids_n, grids_f, touched, preds, int(P[PW]), int(P[PH]), int(P[PCELL]),
                            P[PTSCALE], P[PBW], int(P[PBLOCK]), int(P[PSEEDMIN]), P[PHALF], P[PMERGE], P[PRADIUS],
                            int(P[PMINEV]), int(P[PMAXIT]), P[PEXT])
    else:
        meas = np.empty((0, 2))
        ages = np.empty(0)
    hn, n_end = step_tracks(T, preds, meas, ages, t_start, t_end, int(P[PORDER]), P[PQ], P[PR], P[PGATE],
                            int(P[PCONF]), P[PCOAST], P[PMINLIFE], int(P[PW]), int(P[PH]), P[PHALF],
                            P[PVX0], P[PVY0], P[PVSTD], ids, hist, hn, ended)
    if x.shape[0]:
        ln = gather_into(x, y, t, p, T, P[PHALF] + P[PMARGIN], lt, lx, ly, lp, lu, ln)
    live = 0
    for k in range(T.shape[0]):
        if T[k, ALIVE] != 0:
            live += 1
    return hn, n_end, ln, live
