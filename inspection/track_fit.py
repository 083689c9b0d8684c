"""A track state fitted to track rows by least squares, with the covariance of what it fitted.

The sorter predicts an object's crossing of the ejection line from a state
fitted over the rows of the object's fully-visible span
(:meth:`~evsort.inspection.objects.ObjectSummary.from_sample`), and refits it
when the tracker's later states arrive (the ``eject`` stage's refinement). The
fit is a polynomial per axis in time — a straight line for constant velocity,
a parabola for constant acceleration — evaluated at the newest row. Its
covariance (parameter covariance scaled by the residual variance, in the
:class:`~evsort.inspection.objects.TrackState` layout: position, velocity,
acceleration per axis) says how far the prediction can be trusted:
:func:`~evsort.inspection.sorting.crossing_sigma_us` turns it into a spread of
the crossing time.
"""

from __future__ import annotations

import numba
import numpy as np

from .objects import TrackState

__all__ = ["fit_state", "rows_in_span"]


def _state_and_cov(coef: np.ndarray, s2: float, inv: np.ndarray, deg: int) -> tuple[np.ndarray, np.ndarray]:
    """One axis's state (position, velocity, acceleration) and its 3 × 3 covariance from its fitted coefficients."""
    # state (p, v, a) = J · coef with J = diag(1, 1, 2): a = 2·c2
    j = np.array([1.0, 1.0, 2.0])[: deg + 1]
    cov = np.zeros((3, 3))
    cov[: deg + 1, : deg + 1] = (s2 * inv) * np.outer(j, j)
    state = np.zeros(3)
    state[: deg + 1] = j * coef
    return state, cov


def _fit_axes(tm: np.ndarray, values: np.ndarray, deg: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """State and covariance per column of ``values`` (n × axes), by least squares on the columns 1, τ, τ².

    Both axes share the design matrix, so one normal-equation inverse serves them
    (the sorter fits at every decision and at every later track state while it
    refines: ~10 numpy calls instead of ~40). A singular design (fewer distinct
    times than coefficients) falls back to the minimum-norm :func:`numpy.linalg.lstsq`.
    """
    X = np.vander(tm, deg + 1, increasing=True)  # columns 1, τ, τ²
    n = tm.shape[0]
    gram = X.T @ X
    try:
        inv = np.linalg.inv(gram)
        coef = inv @ (X.T @ values)
        if not np.all(np.isfinite(coef)):
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:
        inv = np.zeros((deg + 1, deg + 1))
        coef = np.linalg.lstsq(X, values, rcond=None)[0]
    resid = values - X @ coef
    dof = n - (deg + 1)
    s2 = (resid * resid).sum(axis=0) / dof if dof > 0 else np.zeros(values.shape[1])
    return [_state_and_cov(coef[:, a], float(s2[a]), inv, deg) for a in range(values.shape[1])]


@numba.njit(cache=True, nogil=True)
def _fit_kernel(rows, deg, states, covs):
    """Least squares of ``x`` and ``y`` (``rows`` columns 1, 2) on 1, τ, τ² (τ ms before the last row's ``t``, column
    0) into ``states`` (2, 3), ``covs`` (2, 3, 3), as :func:`_fit_axes` computes them; False (nothing written) when
    the design is singular.

    One pass sums the normal equations of both axes, a Gauss–Jordan inverse (at most 3 × 3) solves them, a second
    pass sums the residuals: the fit sits on the decision's path (numpy's per-call costs were ~0.3 ms of it). The
    rows are read in place (column copies cost as much as the fit).
    """
    t = rows[:, 0]
    x = rows[:, 1]
    y = rows[:, 2]
    n = t.shape[0]
    d = deg + 1
    t_ref = t[n - 1]
    gram = np.zeros((3, 3))
    rhs = np.zeros((3, 2))
    pw = np.ones(3)
    for i in range(n):
        tau = (t[i] - t_ref) / 1000.0
        pw[1] = tau
        pw[2] = tau * tau
        for a in range(d):
            for b in range(d):
                gram[a, b] += pw[a] * pw[b]
            rhs[a, 0] += pw[a] * x[i]
            rhs[a, 1] += pw[a] * y[i]
    m = np.zeros((3, 6))
    for a in range(d):
        for b in range(d):
            m[a, b] = gram[a, b]
        m[a, d + a] = 1.0
    for c in range(d):
        piv = c
        for r in range(c + 1, d):
            if abs(m[r, c]) > abs(m[piv, c]):
                piv = r
        if m[piv, c] == 0.0:
            return False
        for k in range(2 * d):
            m[c, k], m[piv, k] = m[piv, k], m[c, k]
        f = m[c, c]
        for k in range(2 * d):
            m[c, k] /= f
        for r in range(d):
            if r != c:
                g = m[r, c]
                for k in range(2 * d):
                    m[r, k] -= g * m[c, k]
    coef = np.zeros((3, 2))
    for a in range(d):
        for b in range(d):
            coef[a, 0] += m[a, d + b] * rhs[b, 0]
            coef[a, 1] += m[a, d + b] * rhs[b, 1]
    ss0 = 0.0
    ss1 = 0.0
    for i in range(n):
        tau = (t[i] - t_ref) / 1000.0
        r0 = x[i] - (coef[0, 0] + coef[1, 0] * tau + coef[2, 0] * tau * tau)
        r1 = y[i] - (coef[0, 1] + coef[1, 1] * tau + coef[2, 1] * tau * tau)
        ss0 += r0 * r0
        ss1 += r1 * r1
    dof = n - d
    j = np.array([1.0, 1.0, 2.0])  # state (p, v, a) = J · coef with J = diag(1, 1, 2): a = 2·c2
    for axis in range(2):
        s2 = (ss0 if axis == 0 else ss1) / dof if dof > 0 else 0.0
        for a in range(3):
            states[axis, a] = j[a] * coef[a, axis] if a < d else 0.0
            for b in range(3):
                covs[axis, a, b] = s2 * m[a, d + b] * j[a] * j[b] if a < d and b < d else 0.0
    return True


def fit_state(rows: np.ndarray, deg: int, object_id: int) -> TrackState:
    """The state at the newest of ``rows`` (columns t µs, x px, y px, …) fitted with a degree-``deg`` polynomial.

    ``deg`` is 1 (constant velocity) or 2 (constant acceleration); with no more
    rows than ``deg`` the newest row's own position and velocity (columns 3, 4
    when present) are returned without a covariance.
    """
    rows = np.asarray(rows, np.float64)
    oid = int(object_id)
    if rows.shape[0] == 0:
        raise ValueError("fit_state: no rows")
    if rows.shape[0] <= deg:
        last = rows[-1]
        vx, vy = (float(last[3]), float(last[4])) if rows.shape[1] >= 5 else (0.0, 0.0)
        return TrackState(oid, float(last[0]), float(last[1]), float(last[2]), vx, vy)
    t_ref = float(rows[-1, 0])
    states, covs = np.empty((2, 3)), np.empty((2, 3, 3))
    if not _fit_kernel(rows, int(deg), states, covs):  # a singular design: the minimum-norm fit
        tm = (rows[:, 0] - t_ref) / 1000.0
        (sx, cx), (sy, cy) = _fit_axes(tm, rows[:, 1:3], deg)
        states, covs = np.stack([sx, sy]), np.stack([cx, cy])
    # one tolist() rather than six float(a[i]) (each a numpy scalar made and converted): the same doubles
    (px, vx, ax), (py, vy, ay) = states.tolist()
    return TrackState(oid, t_ref, px, py, vx, vy, ax, ay, covs)


@numba.njit(cache=True, nogil=True)
def rows_in_span(t, lo, hi):
    """``(i0, i1, together)``: the first and one past the last index with ``lo <= t <= hi``, and whether every index
    between them is inside too (then ``rows[i0:i1]`` is ``rows[(t >= lo) & (t <= hi)]``; ``i0 == i1`` when none).

    One pass instead of three numpy calls and a boolean gather on the decision's path
    (:meth:`~evsort.inspection.objects.ObjectSummary.from_sample`); track rows come in time order, so they are
    together except in unusual input, where the caller falls back to the mask.
    """
    i0 = -1
    i1 = 0
    count = 0
    for i in range(t.shape[0]):
        if t[i] >= lo and t[i] <= hi:
            if i0 < 0:
                i0 = i
            i1 = i + 1
            count += 1
    if i0 < 0:
        return 0, 0, True
    return i0, i1, count == i1 - i0
