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


def _axis_fit(tm: np.ndarray, values: np.ndarray, deg: int) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients (constant first) and their 3 × 3 covariance in (position, velocity, acceleration) order."""
    X = np.vander(tm, deg + 1, increasing=True)  # columns 1, τ, τ²
    coef, *_ = np.linalg.lstsq(X, values, rcond=None)
    n = tm.shape[0]
    resid = values - X @ coef
    dof = n - (deg + 1)
    s2 = float(resid @ resid) / dof if dof > 0 else 0.0
    try:
        inv = np.linalg.inv(X.T @ X)
    except np.linalg.LinAlgError:
        inv = np.zeros((deg + 1, deg + 1))
    # state (p, v, a) = J · coef with J = diag(1, 1, 2): a = 2·c2
    J = np.diag([1.0, 1.0, 2.0])[: deg + 1, : deg + 1]
    cov = np.zeros((3, 3))
    cov[: deg + 1, : deg + 1] = J @ (s2 * inv) @ J.T
    state = np.zeros(3)
    state[: deg + 1] = J @ coef
    return state, cov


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
    sx, cx = _axis_fit(tm, rows[:, 1], deg)
    sy, cy = _axis_fit(tm, rows[:, 2], deg)
    return TrackState(
        oid, t_ref, float(sx[0]), float(sy[0]), float(sx[1]), float(sy[1]), float(sx[2]), float(sy[2]),
        np.stack([cx, cy]),
    )
