"""Kalman filtering and Rauch–Tung–Striebel smoothing of one object's centre.

:class:`CentreFilter` is a one-slot view of the mean-shift tracker's track table
(:mod:`._table`): the same model (constant velocity or constant acceleration per
image axis, time in ms, velocities in px/ms), the same numba kernels, the same
history layout and smoother. Trackers that keep their tracks in Python (the
cluster tracker) use it; the mean-shift tracker runs the kernels on its table
directly.
"""

from __future__ import annotations

import numpy as np

from . import _table
from ._layout import PARAMS


class CentreFilter:
    """Kalman filter of an object's centre on both axes, with a history for smoothing.

    Parameters
    ----------
    t_us : float
        Time of the first measurement.
    xy : (float, float)
        First measured centre in pixels.
    model : {"cv", "ca"}
        Constant velocity or constant acceleration.
    measurement_px : float
        Standard deviation of a centre measurement.
    process : float
        Spectral density of the white noise driving the model (px²/ms³ for cv, px²/ms⁵ for ca).
    velocity : (float, float)
        Initial velocity guess in px/ms (e.g. the scene's typical motion).
    velocity_std : float
        Uncertainty of that guess, px/ms.
    """

    def __init__(self, t_us, xy, model="cv", measurement_px=1.0, process=0.05, velocity=(0.0, 0.0), velocity_std=5.0):
        self.order = 2 if model == "cv" else 3
        self.q = float(process)
        self.r = float(measurement_px) ** 2
        self._T = np.zeros((1, _table.NCOL))
        # _birth reads the measurement variance and the initial velocity from the tracker's parameter vector
        P = np.zeros(PARAMS.size)
        for field, value in (("r", self.r), ("vx0", velocity[0]), ("vy0", velocity[1]), ("vstd", velocity_std)):
            P[PARAMS.offset(field)] = float(value)
        _table._birth(self._T, 0, 1.0, 1.0, float(t_us), np.array([float(xy[0]), float(xy[1])]), float(t_us), P)
        self._F = np.zeros((3, 3))
        self._Q = np.zeros((3, 3))
        self._hist = np.zeros((64, _table.HCOL))
        self._n = _table._log(self._T, 0, float(t_us), self._hist, 0)

    @property
    def t(self) -> float:
        return float(self._T[0, _table.TF])

    @property
    def t_first(self) -> float:
        return float(self._T[0, _table.T_FIRST])

    @property
    def s(self) -> np.ndarray:
        """State (2 axes × order): position, velocity[, acceleration]."""
        return self._T[0, _table.STATE : _table.STATE + 6].reshape(2, 3)[:, : self.order]

    def predicted(self, t_us: float) -> np.ndarray:
        """Centre (x, y) predicted at ``t_us`` without changing the filter."""
        return _table.predicted_centres(self._T, float(t_us))[0]

    def step(self, t_us: float, z=None) -> None:
        """Predict to ``t_us`` and, when ``z`` (x, y) is given, update with that measured centre."""
        dt = (float(t_us) - self.t) / 1000.0
        _table._fq(self.order, dt, self.q, self._F, self._Q)
        _table._predict_row(self._T, 0, self.order, dt, self.q, self._F, self._Q)
        if z is not None:
            _table._update_row(self._T, 0, self.order, float(z[0]), float(z[1]), self.r)
        self._T[0, _table.TF] = float(t_us)
        if self._n == self._hist.shape[0]:
            self._hist = np.concatenate([self._hist, np.zeros_like(self._hist)])
        self._n = _table._log(self._T, 0, float(t_us), self._hist, self._n)

    def smoothed(self) -> tuple[np.ndarray, np.ndarray]:
        """RTS-smoothed states over the history: times (µs, increasing) and states ``(n, 2, 3)``."""
        ts, states = _table.smooth_rows(self._hist, np.arange(self._n), self.order, self.q)
        keep = np.concatenate([[True], np.diff(ts) > 0])
        return ts[keep], states[keep]
