"""The HATS + SVM margins of one object with the work that does not depend on the object done once.

A sorter decides one object at a time, and for ``hats_svm`` the general path
(:func:`.inputs.sample_input`, then ``x @ Wᵀ + b``) spends a fair part of its time
around the two kernels: building the CBW result and its window list, an ``Events``
slice, the HATS buffers, the image reshuffle, the float64 copy, imports and spec
look-ups (profiled in the hand-off packet: docs/classifiers.md § Speed). Here the
spec is read once, the buffers are allocated once, CBW's best window is taken
from the contrast curve directly (or from the curve the tracker counted while the
track lived, when the sample carries one for its span and the spec's window:
:mod:`evsort.plugins.windows.incremental`), and one kernel normalises the HATS surfaces
straight into the float64 feature vector in the image layout the model was trained on.

Every number is computed by the same operations as on the general path (the same
CBW and HATS kernels; ``float32(sum * (1 / count))`` widened to float64; the same
matrix product), so margins, scores and decisions are bit for bit the same
(tests/plugins/classifiers/test_hats_svm_path.py). Samples that carry a window or
representation stage's results, samples without events or without a span, and
specs other than a single-interval CBW window with HATS of default decay and
memory, go the general path.
"""

from __future__ import annotations

import numba
import numpy as np

from evsort.inspection.objects import ObjectSample
from evsort.plugins.representations._hats import HatsSettings, hats_kernel
from evsort.plugins.representations.hats import hats_grid
from evsort.plugins.representations.stages import MADE_BY_KEY
from evsort.plugins.windows._contrast import Grid, contrast_curve_kernel, scratch_for
from evsort.plugins.windows.functional import sample_span
from evsort.plugins.windows.incremental import CONTRAST_CURVE_KEY
from evsort.plugins.windows.stages import WINDOW_SPEC_KEY

from .inputs import _cbw_params

__all__ = ["HatsSvmPath", "best_window_kernel", "hats_features_kernel"]


@numba.njit(cache=True, nogil=True)
def hats_features_kernel(hist, counts, cells_across, cells_down, out):
    """``out`` (float64, flat ``(2, cells_down*S, cells_across*S)``): ``float32(hist / max(1, counts))`` per cell
    and polarity at the cell's place in the image (:func:`~evsort.plugins.representations.hats_image`'s layout).

    The product is rounded to float32 first, as the HATS representation stores it, then widened. ``hist`` and
    ``counts`` are left zeroed for the next object (two ``fill`` calls cost ~10 µs more). A cell and polarity
    without events (most of them: 70–85 % on the balls) has all-zero surfaces (only its own events add to them),
    so its place is written 0.0 without reading or clearing ``hist``; ``hist`` is read flat (~1.4x less CPU than
    with four indices).
    """
    s = hist.shape[2]
    ss = s * s
    row = cells_across * s
    plane = cells_down * s * row
    flat = hist.reshape(-1)
    for cy in range(cells_down):
        for cx in range(cells_across):
            c = cy * cells_across + cx
            for q in range(2):
                n = counts[c, q]
                at0 = q * plane + cy * s * row + cx * s
                if n == 0:  # float32(0.0 * 1.0) widened: +0.0, what the division would give
                    for a in range(s):
                        for b in range(s):
                            out[at0 + a * row + b] = 0.0
                    continue
                counts[c, q] = 0
                inv = 1.0 / n
                src = (c * 2 + q) * ss
                for a in range(s):
                    for b in range(s):
                        out[at0 + a * row + b] = np.float64(np.float32(flat[src + a * s + b] * inv))
                        flat[src + a * s + b] = 0.0


@numba.njit(cache=True, nogil=True)
def best_window_kernel(counts, n, origin_us, step_us, window_us, window):
    """Start of CBW's best window: ``origin_us + step_us * argmax(counts[:n])`` (the first of equal maxima, as
    :func:`numpy.argmax`), also left in ``window`` as ``(t0, t0 + window_us)``: one call for the slice, the argmax
    and the two stores."""
    k = 0
    for i in range(1, n):
        if counts[i] > counts[k]:
            k = i
    t0 = origin_us + step_us * k
    window[0] = t0
    window[1] = t0 + window_us
    return t0


class HatsSvmPath:
    """Margins ``x·Wᵀ + b`` of one sample for a CBW + HATS spec, on buffers allocated at set-up.

    Build it with :meth:`for_spec` (None when the spec is not one it covers).
    """

    def __init__(self, spec: dict, coef: np.ndarray, intercept: np.ndarray):
        window = _cbw_params(spec["window"])
        params = spec.get("params", {})
        self.roi = int(spec["roi_size"])
        self.window_us, self.rho, self.step_us = window["window_us"], window["rho"], window["step_us"]
        cell = int(params.get("cell_size", 3))
        surface = 2 * int(params.get("rho", 1)) + 1
        self.cells_across, self.cells_down = hats_grid(self.roi, self.roi, cell)
        n_cells = self.cells_across * self.cells_down
        self.settings = HatsSettings(
            self.roi, self.roi, cell, int(params.get("rho", 1)), float(params.get("tau_us", 1000.0)), -1, False
        )
        # HATS sums and counts: zero, and left zeroed by hats_features_kernel after each object
        self.acc = np.zeros((n_cells, 2, surface, surface), np.float64)
        self.counts = np.zeros((n_cells, 2), np.int64)
        self.window = np.zeros(2, np.int64)  # the chosen window (t0, t1): searched in the events as one array
        self.x = np.zeros((1, 2 * n_cells * surface * surface), np.float64)
        self.coef_t = coef.T
        self.intercept = intercept
        self.margins = np.zeros((1, coef.shape[0]), np.float64)
        self.curve = np.zeros(0, np.int64)

    @classmethod
    def for_spec(cls, spec: dict, coef: np.ndarray, intercept: np.ndarray) -> HatsSvmPath | None:
        """The path for ``spec``, or None when the spec is not a one-interval CBW window with default-decay HATS
        whose feature count matches ``coef`` (the general path then decides, and reports what is wrong)."""
        window = spec.get("window", {})
        params = spec.get("params", {})
        if spec.get("representation") != "hats" or window.get("kind") != "cbw" or "roi_size" not in spec:
            return None
        if _cbw_params(window)["n_intervals"] != 1 or set(params) - {"cell_size", "rho", "tau_us"}:
            return None
        cell, rho = int(params.get("cell_size", 3)), int(params.get("rho", 1))
        # an invalid spec: the general path reports it at the first object
        if rho < 0 or 2 * rho + 1 > cell or not float(params.get("tau_us", 1000.0)) > 0:
            return None
        cells_across, cells_down = hats_grid(int(spec["roi_size"]), int(spec["roi_size"]), cell)
        features = 2 * cells_across * cells_down * (2 * rho + 1) ** 2
        return cls(spec, coef, intercept) if features == coef.shape[1] else None

    def _window(self, sample: ObjectSample) -> tuple[int, int] | None:
        """CBW's best window in the sample's span (:func:`~evsort.plugins.windows.cbw`'s ``.best``, N = 1), also left
        in :attr:`window`."""
        a, b = sample_span(sample)
        if b <= a:
            return None
        carried = sample.features.get(CONTRAST_CURVE_KEY)  # counted while the track lived (lagged placement)
        if carried is not None:
            counts = carried.positions_for((a, b), self.window_us, self.rho, self.step_us)
            if counts is not None:
                t0 = best_window_kernel(counts, counts.shape[0], a, self.step_us, self.window_us, self.window)
                return t0, t0 + self.window_us
        ev = sample.events
        positions = max(1, (b - a - self.window_us) // self.step_us + 1)
        if self.curve.shape[0] < positions:
            self.curve = np.zeros(2 * positions, np.int64)
        counts = self.curve[:positions]
        grid = Grid(self.roi, self.roi, self.rho, self.window_us, a, self.step_us, positions)
        contrast_curve_kernel(ev.t, ev.x, ev.y, ev.p, grid, scratch_for(len(ev), grid), counts)
        t0 = best_window_kernel(counts, positions, a, self.step_us, self.window_us, self.window)
        return t0, t0 + self.window_us

    def sample_margins(self, sample: ObjectSample) -> np.ndarray | None:
        """``(1, n_classes)`` margins of ``sample``, or None for a sample the general path takes (stage results to
        reuse, no events or no span to search, events of another sensor size)."""
        ev = sample.events
        features = sample.features
        if len(ev) == 0 or ev.width != self.roi or ev.height != self.roi:
            return None
        if features and (WINDOW_SPEC_KEY in features or MADE_BY_KEY in features):
            return None
        if self._window(sample) is None:
            return None
        i0, i1 = ev.t.searchsorted(self.window)  # an int64 array: ~4x faster than from a tuple
        hats_kernel(ev.t[i0:i1], ev.x[i0:i1], ev.y[i0:i1], ev.p[i0:i1], self.settings, self.acc, self.counts)
        hats_features_kernel(self.acc, self.counts, self.cells_across, self.cells_down, self.x[0])
        np.matmul(self.x, self.coef_t, out=self.margins)
        np.add(self.margins, self.intercept, out=self.margins)
        return self.margins.copy()
