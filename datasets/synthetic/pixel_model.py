"""The DVS pixel model: how a pixel turns its light into ON/OFF events.

Per pixel, at every render step ``t_k`` at which the pixel is sampled:

1. Photoreceptor: ``u = log(I + dark)`` of the rendered linear intensity ``I``
   (``dark`` models the dark current that keeps black pixels finite).
2. Limited bandwidth: a first-order low-pass of ``u`` with time constant
   ``τ = 1 / (2π f_c)``, updated exactly for an input that varies linearly
   between two samples. Between samples a pixel whose input did not change
   (outside every rendered region) just relaxes towards its last input.
3. Change detection: the filtered value ``y`` is compared with the pixel's
   memorised reference ``r``. Every crossing of ``r + C_on`` (ON) or
   ``r - C_off`` (OFF) gives one event. Crossing times come from the linear
   interpolation of ``y`` between the samples — sub-step timestamps.
4. Refractory period: after an event the pixel is held in reset for
   ``t_ref``; when the reset ends, the reference takes the (filtered) input of
   that moment. Changes during the reset give no events, so a fast edge gives
   about (its duration / ``t_ref``) events however large its contrast — as on
   a real DVS — and events of one pixel are at least ``t_ref`` apart. With
   ``t_ref = 0`` this is the ideal quantiser: ``m`` thresholds, ``m`` events.
5. Timestamp jitter: Gaussian, ``σ_jitter``, clipped at ±3σ.

Per-pixel mismatch: ``C_on``/``C_off`` are drawn once per pixel from
``N(C, σ_C)`` (clipped at ``C_min``). The reference starts at a random point
between the two thresholds so that a moving texture does not fire in lockstep.

Background activity and hot pixels are independent Poisson / renewal
processes added on top (:mod:`.noise`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numba
import numpy as np

from evsort.inspection.errors import ConfigError

#: Events a pixel may emit in one render step; further crossings wait for the next step.
MAX_EVENTS_PER_STEP = 8
NEVER = -1.0e18


@dataclass(frozen=True)
class PixelParams:
    """Parameters of the pixel model, fixed for a recording.

    Attributes
    ----------
    threshold_on, threshold_off : float
        Nominal contrast thresholds in log intensity.
    threshold_sigma : float
        Standard deviation of the per-pixel threshold mismatch.
    threshold_min : float
        Lower clip of a pixel's threshold.
    refractory_us : float
        Minimum spacing of a pixel's events.
    cutoff_hz : float
        Cut-off frequency of the photoreceptor low-pass; 0 disables the filter.
    jitter_us : float
        Standard deviation of the timestamp jitter.
    dark : float
        Dark-current floor added to the linear intensity before the log.
    """

    threshold_on: float = 0.3
    threshold_off: float = 0.3
    threshold_sigma: float = 0.03
    threshold_min: float = 0.05
    refractory_us: float = 100.0
    cutoff_hz: float = 1000.0
    jitter_us: float = 15.0
    dark: float = 0.004

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"pixel parameter {f.name} must be a finite number >= 0, got {v!r}")
        if self.threshold_on <= 0 or self.threshold_off <= 0 or self.threshold_min <= 0:
            raise ConfigError("contrast thresholds must be > 0")
        if self.dark <= 0:
            raise ConfigError("pixel parameter dark must be > 0 (log of a black pixel)")

    @property
    def tau_us(self) -> float:
        """Low-pass time constant in µs (0 when the filter is off)."""
        return 0.0 if self.cutoff_hz <= 0 else 1e6 / (2 * math.pi * self.cutoff_hz)

    def as_dict(self) -> dict:
        return asdict(self)


def draw_thresholds(p: PixelParams, rng: np.random.Generator, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel ON and OFF thresholds with Gaussian mismatch."""
    c_on = np.maximum(p.threshold_on + p.threshold_sigma * rng.standard_normal((height, width)), p.threshold_min)
    c_off = np.maximum(p.threshold_off + p.threshold_sigma * rng.standard_normal((height, width)), p.threshold_min)
    return c_on.astype(np.float32), c_off.astype(np.float32)


# ---------------------------------------------------------------------------------
# Counter-based random numbers: the same event gets the same jitter however the
# recording is cut into chunks.


@numba.njit(cache=True, nogil=True)
def splitmix64(z):
    z = (z + np.uint64(0x9E3779B97F4A7C15)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    z = ((z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    z = ((z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True, nogil=True)
def hash_normal(key):
    """A standard normal number determined by the 64-bit ``key`` (Box–Muller on two hashes)."""
    a = splitmix64(key)
    b = splitmix64(a)
    u1 = ((a >> np.uint64(11)) + np.uint64(1)) * (1.0 / 9007199254740993.0)
    u2 = (b >> np.uint64(11)) * (1.0 / 9007199254740992.0)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


# ---------------------------------------------------------------------------------
# One pixel, one sample


@numba.njit(cache=True, nogil=True, inline="always")
def pixel_sample(i, u_new, t_k, camera, state, thresholds, out, n_out):
    """Advance pixel ``i`` (flat index) to time ``t_k`` with log input ``u_new``; append its events.

    Parameters
    ----------
    i : int
        Flat pixel index into the state arrays.
    u_new : float
        Log intensity at ``t_k``.
    t_k : float
        Sample time, µs.
    camera : tuple
        ``(h_max, e_max, tau_us, refractory_us, jitter_us, seed)``: the longest span over which the input is
        interpolated (before ``t_k - h_max`` the input is taken as constant at its previous value),
        ``exp(-h_max / tau_us)`` precomputed (most samples span exactly ``h_max``), the pixel parameters and the
        recording seed (uint64) of the jitter.
    state : tuple of 1-D arrays
        ``(u, y, r, ts, tl, n)``: last input, filtered value, reference, sample time, last event time and event
        counter of every pixel.
    thresholds : tuple of 1-D arrays
        ``(c_on, c_off)``: per-pixel thresholds.
    out : tuple of arrays
        ``(t, i, p)`` event buffers (time µs as float64, flat pixel index, polarity); must hold
        ``MAX_EVENTS_PER_STEP`` more events.
    n_out : int
        Events already in the buffers.

    Returns
    -------
    int
        The new number of events in the buffers.
    """
    h_max, e_max, tau_us, refractory_us, jitter_us, seed = camera
    state_u, state_y, state_r, state_ts, state_tl, state_n = state
    c_on, c_off = thresholds
    out_t, out_i, out_p = out
    u_old = state_u[i]
    y_old = state_y[i]
    h_tot = t_k - state_ts[i]
    if h_tot <= 0.0:
        return n_out
    h = h_tot if h_tot < h_max else h_max
    if tau_us > 0.0:
        if h_tot > h:
            y_old = u_old + (y_old - u_old) * math.exp(-(h_tot - h) / tau_us)
        s = (u_new - u_old) / h
        e = e_max if h == h_max else math.exp(-h / tau_us)
        y_new = u_new - s * tau_us + (y_old - u_old + s * tau_us) * e
    else:
        y_old = u_old
        y_new = u_new
    t_a = t_k - h
    dy = y_new - y_old
    r = state_r[i]
    tl = state_tl[i]
    con = c_on[i]
    coff = c_off[i]
    # where the crossing search starts: the step's start, or the end of a pending reset
    t_s = t_a
    y_s = y_old
    t_reset = tl + refractory_us
    if t_reset > state_ts[i]:
        if t_reset > t_k:
            # blind for the whole step: the pixel is held in reset
            state_u[i] = u_new
            state_y[i] = y_new
            state_ts[i] = t_k
            return n_out
        if t_reset > t_a:
            t_s = t_reset
            y_s = y_old + dy * (t_reset - t_a) / h
        r = y_s
    for _ in range(MAX_EVENTS_PER_STEP):
        if y_new >= r + con:
            lvl = r + con
            pol = 1
            beyond = y_s >= lvl
        elif y_new <= r - coff:
            lvl = r - coff
            pol = -1
            beyond = y_s <= lvl
        else:
            break
        if beyond or y_new == y_s:
            tc = t_s
        else:
            tc = t_s + (lvl - y_s) / (y_new - y_s) * (t_k - t_s)
        t_out = tc
        if jitter_us > 0.0:
            key = seed ^ (np.uint64(i) * np.uint64(0xD1B54A32D192ED03)) ^ (state_n[i] * np.uint64(0x9E3779B97F4A7C15))
            z = hash_normal(key)
            if z > 3.0:
                z = 3.0
            elif z < -3.0:
                z = -3.0
            t_out += z * jitter_us
        state_n[i] += np.uint64(1)
        out_t[n_out] = t_out
        out_i[n_out] = i
        out_p[n_out] = pol
        n_out += 1
        tl = tc
        r = lvl
        t_reset = tc + refractory_us
        if t_reset > t_k:
            break  # held in reset into the next step, which then sets the reference
        # the reset ends inside this step: the reference becomes the input at that moment
        if refractory_us > 0.0:
            y_s = y_old + dy * (t_reset - t_a) / h
        else:
            y_s = lvl  # exact: no rounding drift for the ideal quantiser
        t_s = t_reset
        r = y_s
    state_u[i] = u_new
    state_y[i] = y_new
    state_r[i] = r
    state_ts[i] = t_k
    state_tl[i] = tl
    return n_out


@numba.njit(cache=True, nogil=True)
def _trace(t, u, thresholds, pixel, r0, out):
    """One pixel driven by samples ``u`` at times ``t`` from reference ``r0``; returns the events in ``out``.

    ``thresholds`` is ``(c_on, c_off)``, ``pixel`` ``(tau_us, refractory_us, jitter_us, seed)``, ``out``
    ``(out_t, out_p)``.
    """
    c_on, c_off = thresholds
    tau_us, refractory_us, jitter_us, seed = pixel
    out_t, out_p = out
    su = np.array([u[0]])
    sy = np.array([u[0]])
    sr = np.array([r0])
    sts = np.array([t[0]])
    stl = np.array([NEVER])
    sn = np.zeros(1, np.uint64)
    con = np.array([c_on], np.float32)
    coff = np.array([c_off], np.float32)
    oi = np.empty(out_t.shape[0], np.int64)
    n = 0
    for k in range(1, t.shape[0]):
        if n + MAX_EVENTS_PER_STEP > out_t.shape[0]:
            break
        h = t[k] - t[k - 1]
        camera = (h, math.exp(-h / tau_us) if tau_us > 0 else 0.0, tau_us, refractory_us, jitter_us, seed)
        n = pixel_sample(0, u[k], t[k], camera, (su, sy, sr, sts, stl, sn), (con, coff), (out_t, oi, out_p), n)
    return n


def pixel_trace(
    t_us,
    log_intensity,
    params: PixelParams,
    *,
    c_on: float | None = None,
    c_off: float | None = None,
    reference: float | None = None,
    seed: int = 0,
    max_events: int = 1 << 20,
) -> tuple[np.ndarray, np.ndarray]:
    """Events of a single pixel driven by a sampled log-intensity signal.

    Parameters
    ----------
    t_us : array_like of float
        Sample times, increasing, µs.
    log_intensity : array_like of float
        Log intensity at those times; linear in between.
    params : PixelParams
        Pixel model; ``threshold_on``/``threshold_off`` are used unless ``c_on``/``c_off`` are given.
    reference : float, optional
        Initial reference (default: the first sample).
    seed : int
        Seed of the timestamp jitter.

    Returns
    -------
    t : ndarray of float64
        Event times, µs (before rounding to integers).
    p : ndarray of int8
        Polarities.
    """
    t = np.ascontiguousarray(t_us, dtype=np.float64)
    u = np.ascontiguousarray(log_intensity, dtype=np.float64)
    if t.ndim != 1 or t.shape != u.shape or t.size < 2:
        raise ConfigError("pixel_trace needs two 1-D arrays of equal length >= 2")
    if np.any(np.diff(t) <= 0):
        raise ConfigError("pixel_trace: sample times must increase")
    out_t = np.empty(max_events, np.float64)
    out_p = np.empty(max_events, np.int8)
    n = _trace(
        t,
        u,
        (float(params.threshold_on if c_on is None else c_on), float(params.threshold_off if c_off is None else c_off)),
        (float(params.tau_us), float(params.refractory_us), float(params.jitter_us), np.uint64(seed)),
        float(u[0] if reference is None else reference),
        (out_t, out_p),
    )
    return out_t[:n].copy(), out_p[:n].copy()
