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

import numpy as np

from .objects import TrackState

__all__ = ["fit_state"]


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
    tm = (rows[:, 0] - t_ref) / 1000.0
    (sx, cx), (sy, cy) = _fit_axes(tm, rows[:, 1:3], deg)
    return TrackState(
        oid, t_ref, float(sx[0]), float(sy[0]), float(sx[1]), float(sy[1]), float(sx[2]), float(sy[2]),
        np.stack([cx, cy]),
    )
