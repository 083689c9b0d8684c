"""Numba kernel of HATS (Sironi et al. 2018): histograms of averaged local-memory time surfaces.

For each event ``i`` its local memory time surface sums, over the earlier
same-polarity events ``j`` of its own cell at offset ``(dx, dy)`` (``|dx|, |dy| <= rho``)
and at most ``memory`` µs older, ``exp(-(t_i - t_j) / tau)`` (or the linear
``1 - (t_i - t_j) / (3 tau)``), plus 1 at the centre for the event itself. A cell's
histogram is the sum of its events' surfaces divided by their number.

Rather than looking back through the cell's memory for each event (tonic's
``O(n x memory)``), each pixel keeps the sum of ``exp((t_j - base) / tau)`` over its
events still in memory: the surface of event ``i`` at offset ``d`` is that sum at the
pixel ``x_i + d`` times ``exp(-(t_i - base) / tau)``. Events leaving the memory are
subtracted again (one pointer walks behind), and ``base`` moves forward before the
exponent can overflow. Per event: two exponentials and ``(2 rho + 1)^2`` reads.
The linear decay keeps per pixel the count and the sum of times instead.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

#: Move the exponential's base before exp((t - base) / tau) passes e^REBASE (float64 holds e^709).
REBASE = 300.0


class HatsSettings(NamedTuple):
    """What :func:`hats_kernel` computes: the ROI (pixels), cells of ``cell x cell`` pixels, the surface radius
    ``rho``, the decay ``tau_us`` (exponential, or linear when ``linear``) and the memory (µs; ``< 0``: no limit on
    the age of the events looked back on)."""

    width: int
    height: int
    cell: int
    rho: int
    tau_us: float
    memory_us: int
    linear: bool


@numba.njit(cache=True, nogil=True)
def hats_kernel(t, x, y, p, settings, hist, counts):
    """Accumulate un-normalised HATS surfaces into ``hist`` (float64, ``(n_cells, 2, 2rho+1, 2rho+1)``).

    ``settings`` is a :class:`HatsSettings`; ``counts`` (int64, ``(n_cells, 2)``)
    receives the events per cell and polarity.

    The per-pixel sums have a border of ``rho`` pixels, so every event reads the
    full ``(2 rho + 1)^2`` neighbourhood (constant trip counts, unrolled for
    ``rho = 1``) and neighbours outside its cell are weighted 0: the clipped
    loops they replace had data-dependent trip counts (2 or 3 per axis for
    ``K = 3``) and took ~1.2-1.25x the CPU time (A/B on the dense balls' CBW
    windows, docs/representations.md). Weights are exactly 0 or 1, so the sums
    are bit-identical to the clipped ones. The weights are read with 2-D
    indices: a row view per event is reference-counted and cost as much again.
    """
    n = t.shape[0]
    if n == 0:
        return
    width, height, cell, rho, tau, memory, linear = settings
    gw = (width + cell - 1) // cell
    s = 2 * rho + 1
    pw = width + 2 * rho
    plane = pw * (height + 2 * rho)
    flat = hist.reshape(-1)
    sums = np.zeros(2 * plane, dtype=np.float64)  # exp: sum of e_j; linear: number of events
    sum_t = np.zeros(2 * plane, dtype=np.float64)  # linear only: sum of (t_j - base)
    weight = np.empty(n, dtype=np.float64)  # exp: e_j as added, so that leaving the memory subtracts the same value
    inside = np.zeros((cell, s), dtype=np.float64)  # inside[q, d]: 1 when q + d - rho lies in the cell
    for q in range(cell):
        for d in range(s):
            if 0 <= q + d - rho < cell:
                inside[q, d] = 1.0
    base = t[0]
    inv_tau = 1.0 / tau
    inv_3tau = 1.0 / (3.0 * tau)
    k = 0  # oldest event still in memory
    for i in range(n):
        ti = t[i]
        if memory >= 0:
            while t[k] < ti - memory:
                ck = (1 if p[k] > 0 else 0) * plane + (np.int64(y[k]) + rho) * pw + np.int64(x[k]) + rho
                if linear:
                    sums[ck] -= 1.0
                    sum_t[ck] -= t[k] - base
                else:
                    sums[ck] -= weight[k]
                k += 1
        if not linear and (ti - base) * inv_tau > REBASE:
            f = math.exp(-(ti - base) * inv_tau)
            for c in range(2 * plane):
                sums[c] *= f
            for j in range(k, i):
                weight[j] *= f
            base = ti
        pol = 1 if p[i] > 0 else 0
        xi = np.int64(x[i])
        yi = np.int64(y[i])
        cx = xi // cell
        cy = yi // cell
        ci = cy * gw + cx
        qx = xi - cx * cell  # the event's place in its cell (2-D indexing: a row view would be reference-counted)
        qy = yi - cy * cell
        # flat indices as unsigned: numba adds negative-index wraparound code to every signed one (~1.2x the time)
        h0 = np.uint64((ci * 2 + pol) * s * s)  # flat hist index of (dy, dx) = (-rho, -rho)
        c0 = np.uint64(pol * plane + yi * pw + xi)  # padded sums index of (xi - rho, yi - rho)
        uqx = np.uint64(qx)
        uqy = np.uint64(qy)
        us = np.uint64(s)
        upw = np.uint64(pw)
        dt_i = np.float64(ti - base)
        e_i = 1.0
        if linear:
            for dy in range(us):
                row = c0 + dy * upw
                hrow = h0 + dy * us
                for dx in range(us):
                    m = sums[row + dx]
                    w = inside[uqy, dy] * inside[uqx, dx]
                    flat[hrow + dx] += (m - (m * dt_i - sum_t[row + dx]) * inv_3tau) * w
        else:
            e_i = math.exp(dt_i * inv_tau)
            inv_e = 1.0 / e_i
            if s == 3:  # the paper's rho = 1: constant trip counts, unrolled
                for dy in range(np.uint64(3)):
                    wy = inside[uqy, dy] * inv_e
                    row = c0 + dy * upw
                    hrow = h0 + dy * np.uint64(3)
                    for dx in range(np.uint64(3)):
                        flat[hrow + dx] += sums[row + dx] * (wy * inside[uqx, dx])
            else:
                for dy in range(us):
                    wy = inside[uqy, dy] * inv_e
                    row = c0 + dy * upw
                    hrow = h0 + dy * us
                    for dx in range(us):
                        flat[hrow + dx] += sums[row + dx] * (wy * inside[uqx, dx])
        flat[h0 + np.uint64(rho * s + rho)] += 1.0
        counts[np.uint64(ci), np.uint64(pol)] += 1
        c = c0 + np.uint64(rho * pw + rho)
        if linear:
            sums[c] += 1.0
            sum_t[c] += dt_i
        else:
            sums[c] += e_i
            weight[i] = e_i


@numba.njit(cache=True, nogil=True)
def hats_normalise_kernel(hist, counts, out):
    """``out = hist / max(1, counts)`` per cell and polarity, cast to ``out``'s dtype."""
    for c in range(hist.shape[0]):
        for q in range(2):
            inv = 1.0 / max(1, counts[c, q])
            for a in range(hist.shape[2]):
                for b in range(hist.shape[3]):
                    out[c, q, a, b] = hist[c, q, a, b] * inv
