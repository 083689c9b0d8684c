"""The CBW contrast curve built while an object's events arrive, window by window as each completes.

The contrast of window ``k`` (``[a + k·step, a + k·step + T)``) depends only on the
events inside it, so the curve of a span can be computed in stretches of
consecutive positions (:func:`~.functional.contrast_curve` on each) as the events
of each window are known, and the stretches joined equal the curve over the whole
span bit for bit (tests/plugins/windows/test_incremental.py). A tracker that places
an object's events in its ROI once and for all while the track lives (the
``lagged`` placement of :mod:`evsort.plugins.tracking.lagged`) extends a
:class:`CurveBuilder` as it goes; the sample then carries a :class:`ContrastCurve`
and CBW at the decision is only the argmax (:mod:`evsort.plugins.classifiers._hats_svm`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._contrast import Grid, contrast_curve_kernel, scratch_for

__all__ = ["CONTRAST_CURVE_KEY", "ContrastCurve", "CurveBuilder"]

#: ``sample.features[CONTRAST_CURVE_KEY]``: the :class:`ContrastCurve` of the sample's span, when its tracker built one.
CONTRAST_CURVE_KEY = "contrast_curve"


@dataclass(frozen=True)
class ContrastCurve:
    """Contrast of the windows ``[origin_us + k·step_us, … + window_us)``, ``k < len(counts)``, with neighbours
    within ``rho`` pixels (:func:`~.functional.contrast_curve`'s ``contrast``)."""

    origin_us: int
    window_us: int
    rho: int
    step_us: int
    counts: np.ndarray

    def positions_for(self, span: tuple[int, int], window_us: int, rho: int, step_us: int) -> np.ndarray | None:
        """The curve of CBW over ``span`` with these parameters (one interval), or None when this curve is not it."""
        a, b = int(span[0]), int(span[1])
        if (a, int(window_us), int(rho), int(step_us)) != (self.origin_us, self.window_us, self.rho, self.step_us):
            return None
        n = max(1, (b - a - self.window_us) // self.step_us + 1)
        return self.counts[:n] if self.counts.shape[0] >= n else None


class CurveBuilder:
    """The contrast curve from a span's start, extended as windows complete.

    Parameters
    ----------
    roi : int
        Side of the ROI the events are placed in.
    window_us, rho, step_us : int
        CBW's window length, neighbourhood radius and slide step.
    """

    def __init__(self, roi: int, window_us: int, rho: int, step_us: int):
        self.roi, self.window_us, self.rho, self.step_us = int(roi), int(window_us), int(rho), int(step_us)
        self.origin_us: int | None = None
        self.counts = np.zeros(64, np.int64)
        self.done = 0  # windows computed

    def extend(self, t, x, y, p, origin_us: int | None, complete_until_us: int) -> None:
        """Compute the windows from ``origin_us`` that end by ``complete_until_us``.

        ``t, x, y, p`` are all the events placed so far (time order); every event
        before ``complete_until_us`` must be among them. A new origin starts the
        curve again; None (no span yet) leaves it empty. The windows are counted
        once at least a window length of new positions is complete: a stretch
        re-reads the window length of events before it, so shorter stretches
        would read the events many times over.
        """
        if origin_us != self.origin_us:
            self.origin_us, self.done = origin_us, 0
        if self.would_count(origin_us, complete_until_us):
            self.compute_to(t, x, y, p, self._complete(origin_us, complete_until_us))

    def _complete(self, origin_us: int, complete_until_us: int) -> int:
        """Windows from ``origin_us`` that end by ``complete_until_us``."""
        return (int(complete_until_us) - origin_us - self.window_us) // self.step_us + 1

    def would_count(self, origin_us: int | None, complete_until_us: int) -> bool:
        """Whether :meth:`extend` with this origin and time counts windows, so that a caller can skip gathering the
        events when it does not. Windows depend only on their events, so a curve kept across a skipped change of
        origin and back is still the curve of that origin."""
        if origin_us is None:
            return False
        done = self.done if origin_us == self.origin_us else 0
        return (self._complete(origin_us, complete_until_us) - done) * self.step_us >= self.window_us

    def compute_to(self, t, x, y, p, n: int) -> None:
        """Compute windows ``done … n - 1`` from the events ``t, x, y, p`` (which must hold all of theirs)."""
        if n <= self.done or self.origin_us is None:
            return
        if self.counts.shape[0] < n:
            grown = np.zeros(max(n, 2 * self.counts.shape[0]), np.int64)
            grown[: self.done] = self.counts[: self.done]
            self.counts = grown
        start = self.origin_us + self.done * self.step_us
        grid = Grid(self.roi, self.roi, self.rho, self.window_us, start, self.step_us, n - self.done)
        out = self.counts[self.done : n]
        if t.shape[0]:
            contrast_curve_kernel(t, x, y, p, grid, scratch_for(t.shape[0], grid), out)
        else:
            out[:] = 0
        self.done = n

    def curve(self, t, x, y, p, span: tuple[int, int]) -> ContrastCurve:
        """The whole curve of CBW over ``span`` (one interval), given all the object's events: the windows not yet
        computed are computed now (all of them when the span starts elsewhere than the curve so far)."""
        a, b = int(span[0]), int(span[1])
        if a != self.origin_us:
            self.origin_us, self.done = a, 0
        n = max(1, (b - a - self.window_us) // self.step_us + 1)
        self.compute_to(t, x, y, p, n)
        return ContrastCurve(a, self.window_us, self.rho, self.step_us, self.counts[:n].copy())
