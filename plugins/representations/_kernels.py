"""Numba kernels of the dense event representations: one pass over contiguous columns each.

Polarity index everywhere: 0 = OFF (p = -1), 1 = ON (p = +1), tonic's channel order.
Images are ``(…, height, width)``: row ``y``, column ``x``. Kernels that keep state
between calls (reconstruction, last-time maps) take it as arrays updated in place,
so a stream cut into packets gives the same result as the whole stream.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

#: Last-time value of a pixel that has not fired yet.
NEVER = np.int64(-(2**62))


@numba.njit(cache=True, nogil=True)
def histogram_kernel(x, y, p, out):
    """Add one per event to ``out[pol, y, x]`` (``out`` shape ``(2, H, W)``, any numeric dtype)."""
    for i in range(x.shape[0]):
        out[1 if p[i] > 0 else 0, y[i], x[i]] += 1


@numba.njit(cache=True, nogil=True)
def last_times_kernel(t, x, y, p, last, by_polarity):
    """Latest event time per pixel into ``last``: ``(2, H, W)`` per polarity, or ``(1, H, W)`` for any polarity."""
    for i in range(t.shape[0]):
        c = (1 if p[i] > 0 else 0) if by_polarity else 0
        last[c, y[i], x[i]] = t[i]


@numba.njit(cache=True, nogil=True)
def exp_decay_kernel(last, t_ref, tau, out):
    """``out = exp(-(t_ref - last) / tau)`` where a pixel has fired, 0 elsewhere (flat views of equal size)."""
    inv = 1.0 / tau
    for k in range(last.shape[0]):
        v = last[k]
        out[k] = 0.0 if v == NEVER else math.exp(-(t_ref - v) * inv)


@numba.njit(cache=True, nogil=True)
def lut_kernel(last, t_ref, lut, out):
    """``out = lut[t_ref - last]`` (0 past the table's end and for pixels that never fired); flat views."""
    n_lut = lut.shape[0]
    for k in range(last.shape[0]):
        v = last[k]
        if v == NEVER:
            out[k] = 0
            continue
        d = t_ref - v
        d = max(d, 0)
        out[k] = lut[d] if d < n_lut else 0


@numba.njit(cache=True, nogil=True)
def voxel_grid_kernel(t, x, y, p, t0, scale, n_bins, out):
    """Bilinear-in-time voxel grid: the event at ``tau = (t - t0) * scale`` splits ``p`` over bins ``floor(tau)``, +1.

    ``out`` ``(n_bins, H, W)`` float; weights landing at a bin ``>= n_bins`` (or ``< 0``) are dropped.
    """
    for i in range(t.shape[0]):
        tau = (t[i] - t0) * scale
        b = math.floor(tau)
        w_right = tau - b
        b = np.int64(b)
        pol = 1.0 if p[i] > 0 else -1.0
        if 0 <= b < n_bins:
            out[b, y[i], x[i]] += pol * (1.0 - w_right)
        if 0 <= b + 1 < n_bins:
            out[b + 1, y[i], x[i]] += pol * w_right


@numba.njit(cache=True, nogil=True)
def spikes_kernel(t, x, y, p, t0, bin_us_num, bin_us_den, n_bins, out, count):
    """Spike tensor ``out[bin, pol, y, x]``: bin ``floor((t - t0) * den / num)``, clipped to ``[0, n_bins)``.

    The bin width is the rational ``num / den`` µs (exact integer arithmetic);
    ``count`` False sets 1 per spike, True counts events.
    """
    for i in range(t.shape[0]):
        b = ((t[i] - t0) * bin_us_den) // bin_us_num
        if b < 0:
            b = 0
        elif b >= n_bins:
            b = n_bins - 1
        c = 1 if p[i] > 0 else 0
        if count:
            out[b, c, y[i], x[i]] += 1
        else:
            out[b, c, y[i], x[i]] = 1


@numba.njit(cache=True, nogil=True)
def reconstruction_kernel(t, x, y, p, width, level, t_last, alpha, sigma):
    """Scheerlinck's event-only complementary filter, per event: ``L <- exp(-alpha * dt) * L + p * sigma``.

    ``level`` (float64, flat ``H*W``) is the brightness relative to mid-grey and
    ``t_last`` (int64, flat) the time of each pixel's last update; both updated in
    place. ``alpha`` per µs.
    """
    for i in range(t.shape[0]):
        c = np.int64(y[i]) * width + np.int64(x[i])
        tl = t_last[c]
        decay = 1.0 if tl == NEVER else math.exp(-alpha * (t[i] - tl))
        level[c] = decay * level[c] + (sigma if p[i] > 0 else -sigma)
        t_last[c] = t[i]


@numba.njit(cache=True, nogil=True)
def reconstruction_readout_kernel(level, t_last, t_ref, alpha, out):
    """Every pixel decayed to ``t_ref``: ``out = exp(-alpha * (t_ref - t_last)) * level`` (flat)."""
    for k in range(level.shape[0]):
        tl = t_last[k]
        if tl == NEVER:
            out[k] = 0.0
        else:
            d = t_ref - tl
            out[k] = level[k] * math.exp(-alpha * d) if d > 0 else level[k]


class SequenceFrame(NamedTuple):
    """How :func:`pixel_sequences_kernel` indexes and scales: the ROI width and pixel count (``width * height``),
    the window start ``t0`` (µs: a pixel's first event counts its time from there) and ``1 / window length``."""

    width: int
    n_pixels: int
    t0: int
    inv_span: float


class PackedSequences(NamedTuple):
    """:func:`pixel_sequences_kernel`'s output arrays: ``offsets`` (``n_pixels + 1`` int64, CSR over all pixels),
    ``order_pixels`` (int64, each packed event's flat pixel) and ``features`` (``(n, 2)``: polarity, normalised
    time since the pixel's previous event)."""

    offsets: np.ndarray
    order_pixels: np.ndarray
    features: np.ndarray


@numba.njit(cache=True, nogil=True)
def pixel_sequences_kernel(t, x, y, p, frame, out):
    """Pack events by pixel (counting sort, time order kept within a pixel) with MatrixLSTM's two features.

    ``frame`` is a :class:`SequenceFrame`, ``out`` a :class:`PackedSequences`:
    ``features[k] = (polarity, (t - t_prev) * inv_span)`` for the k-th packed
    event, ``t_prev`` the pixel's previous event or ``t0`` for its first.
    """
    width, n_pixels, t0, inv_span = frame
    offsets, order_pixels, features = out
    n = t.shape[0]
    counts = np.zeros(n_pixels + 1, dtype=np.int64)
    for i in range(n):
        counts[np.int64(y[i]) * width + np.int64(x[i]) + 1] += 1
    for k in range(n_pixels):
        counts[k + 1] += counts[k]
    offsets[:] = counts
    last = np.full(n_pixels, t0, dtype=np.int64)
    for i in range(n):
        c = np.int64(y[i]) * width + np.int64(x[i])
        j = counts[c]
        counts[c] = j + 1
        features[j, 0] = 1.0 if p[i] > 0 else -1.0
        features[j, 1] = (t[i] - last[c]) * inv_span
        last[c] = t[i]
        order_pixels[j] = c
