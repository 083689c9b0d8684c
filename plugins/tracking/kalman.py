"""Kalman filtering and Rauch–Tung–Striebel smoothing of object centres.

The two image axes are filtered independently with the same model: constant
velocity (state: position, velocity) or constant acceleration (position,
velocity, acceleration — free fall). Time runs in milliseconds inside, pixels in
space, so velocities are px/ms as the track output reports them. The per-step
maths are small numba kernels: a tracker calls them once per track and packet.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _model(order, dt, q):
    """Transition matrix and process noise for a white-noise derivative of the highest state."""
    F = np.eye(order)
    Q = np.zeros((order, order))
    if order == 2:  # constant velocity, white acceleration
        F[0, 1] = dt
        Q[0, 0] = dt**3 / 3
        Q[0, 1] = Q[1, 0] = dt**2 / 2
        Q[1, 1] = dt
    else:  # constant acceleration, white jerk
        F[0, 1] = dt
        F[0, 2] = dt * dt / 2
        F[1, 2] = dt
        Q[0, 0] = dt**5 / 20
        Q[0, 1] = Q[1, 0] = dt**4 / 8
        Q[0, 2] = Q[2, 0] = dt**3 / 6
        Q[1, 1] = dt**3 / 3
        Q[1, 2] = Q[2, 1] = dt**2 / 2
        Q[2, 2] = dt
    return F, Q * q


@numba.njit(cache=True, nogil=True)
def _predict(s, P, dt, q):
    order = s.shape[1]
    F, Q = _model(order, dt, q)
    sp = np.empty_like(s)
    Pp = np.empty_like(P)
    for a in range(2):
        sp[a] = F @ s[a]
        Pp[a] = F @ P[a] @ F.T + Q
    return sp, Pp, F


@numba.njit(cache=True, nogil=True)
def _update(sp, Pp, zx, zy, r):
    s = sp.copy()
    P = Pp.copy()
    for a in range(2):
        z = zx if a == 0 else zy
        S = Pp[a, 0, 0] + r
        K = Pp[a, :, 0] / S
        s[a] = sp[a] + K * (z - sp[a, 0])
        P[a] = Pp[a] - np.outer(K, Pp[a, 0, :])
    return s, P


@numba.njit(cache=True, nogil=True)
def _rts(xs, Ps, sps, Pps, Fs):
    """RTS smoother over filtered states ``xs`` (n, 2, d) with the predictions that led to each step."""
    n = xs.shape[0]
    out = xs.copy()
    Pout = Ps.copy()
    for k in range(n - 2, -1, -1):
        F = Fs[k + 1]
        for a in range(2):
            C = Ps[k, a] @ F.T @ np.linalg.pinv(Pps[k + 1, a])
            out[k, a] = xs[k, a] + C @ (out[k + 1, a] - sps[k + 1, a])
            Pout[k, a] = Ps[k, a] + C @ (Pout[k + 1, a] - Pps[k + 1, a]) @ C.T
    return out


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
        self.process = float(process)
        self.r = float(measurement_px) ** 2
        d = self.order
        self.s = np.zeros((2, d))
        self.P = np.zeros((2, d, d))
        for a in range(2):
            self.s[a, 0] = xy[a]
            self.s[a, 1] = velocity[a]
            self.P[a] = np.diag(np.array([self.r, velocity_std**2, 0.05**2][:d]))
        self.t = float(t_us)
        eye = np.eye(d)
        self._hist = [(self.t, self.s, self.P, self.s, self.P, eye)]

    @property
    def t_first(self) -> float:
        return self._hist[0][0]

    def predicted(self, t_us: float) -> np.ndarray:
        """Centre (x, y) predicted at ``t_us`` without changing the filter."""
        dt = (t_us - self.t) / 1000.0
        s = self.s
        if self.order == 2:
            return s[:, 0] + s[:, 1] * dt
        return s[:, 0] + s[:, 1] * dt + 0.5 * s[:, 2] * dt * dt

    def step(self, t_us: float, z=None) -> None:
        """Predict to ``t_us`` and, when ``z`` (x, y) is given, update with that measured centre."""
        sp, Pp, F = _predict(self.s, self.P, (t_us - self.t) / 1000.0, self.process)
        if z is not None:
            s, P = _update(sp, Pp, float(z[0]), float(z[1]), self.r)
        else:
            s, P = sp, Pp
        self._hist.append((float(t_us), s, P, sp, Pp, F))
        self.t = float(t_us)
        self.s = s
        self.P = P

    def smoothed(self) -> tuple[np.ndarray, np.ndarray]:
        """RTS-smoothed states over the history: times (µs, increasing) and states ``(n, 2, order)``."""
        ts = np.array([h[0] for h in self._hist])
        xs = np.stack([h[1] for h in self._hist])
        if len(ts) > 1:
            xs = _rts(xs, np.stack([h[2] for h in self._hist]), np.stack([h[3] for h in self._hist]),
                      np.stack([h[4] for h in self._hist]), np.stack([h[5] for h in self._hist]))
        keep = np.concatenate([[True], np.diff(ts) > 0])
        return ts[keep], xs[keep]
