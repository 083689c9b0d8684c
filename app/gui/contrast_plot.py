"""The CBW contrast curve of the selected object: contrast of every window position, the chosen window marked.

The ``cbw`` window stage leaves its
:class:`~evsort.plugins.windows.functional.CBWResult` in ``sample.features["cbw"]``
(with ``keep_curve``, the default). The objects panel keeps a small copy of it per
object (:func:`compact_curve`: at most :data:`CURVE_POINTS` points, each the
largest contrast of the positions it stands for, so the peak stays where it is),
because the sample's events — and the features with them — may be let go.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyqtgraph as pg
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget

__all__ = ["ContrastCurve", "ContrastPlot", "compact_curve", "CURVE_POINTS"]

#: Points of a kept curve at most (4 kB per object).
CURVE_POINTS = 256


@dataclass(frozen=True)
class ContrastCurve:
    """What the plot shows of one object's CBW search."""

    #: window start times (µs, stream time) and their contrast, all intervals in time order
    starts_us: np.ndarray
    contrast: np.ndarray
    #: the window the stage chose ``(t0, t1)`` and its contrast
    best: tuple[int, int]
    best_contrast: int
    window_us: int
    #: the N intervals the span was cut into
    intervals: tuple[tuple[int, int], ...]


def compact_curve(result, max_points: int = CURVE_POINTS) -> ContrastCurve | None:
    """A :class:`ContrastCurve` of a CBW result (None for anything else), at most ``max_points`` points long."""
    starts = getattr(result, "starts", None)
    contrast = getattr(result, "contrast", None)
    if not starts or contrast is None or not hasattr(result, "best"):
        return None
    s = np.concatenate([np.asarray(a, np.int64) for a in starts])
    c = np.concatenate([np.asarray(a, np.int64) for a in contrast])
    if len(s) > max_points:
        # keep, in each run of k positions, the one of highest contrast: the peak survives the thinning
        k = -(-len(s) // max_points)
        pad = (-len(s)) % k
        cp = np.concatenate([c, np.full(pad, -1, np.int64)]).reshape(-1, k)
        pick = np.arange(cp.shape[0]) * k + np.argmax(cp, axis=1)
        s, c = s[pick], c[pick]
    best = tuple(int(v) for v in result.best)
    best_contrast = max(result.best_contrast) if result.best_contrast else int(c.max(initial=0))
    return ContrastCurve(s.copy(), c.astype(np.int32), best, int(best_contrast), int(result.window_us),
                         tuple((int(a), int(b)) for a, b in result.intervals))


class ContrastPlot(QWidget):
    """A small plot of one object's contrast curve (ms after the recording's first event) and its chosen window."""

    def __init__(self, parent=None):
        super().__init__(parent)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        self.caption = QLabel("CBW contrast: select an object")
        self.caption.setObjectName("cbw_caption")
        self.caption.setWordWrap(True)
        lay.addWidget(self.caption)
        self.plot = pg.PlotWidget()
        self.plot.setObjectName("cbw_plot")
        self.plot.setMinimumHeight(110)
        self.plot.setMaximumHeight(170)
        self.plot.setLabel("bottom", "window start (ms)")
        self.plot.setLabel("left", "contrast")
        self.plot.setMenuEnabled(False)
        self.curve = self.plot.plot([], [], pen=pg.mkPen("#4fc3f7", width=1.5))
        self.window = pg.LinearRegionItem((0, 0), movable=False, brush=pg.mkBrush(255, 200, 0, 70),
                                          pen=pg.mkPen("#ffc107"))
        self.plot.addItem(self.window)
        self.window.hide()
        lay.addWidget(self.plot)
        self.plot.hide()  # until there is a curve to show: the table keeps the room
        #: the curve shown and the time (µs) its x axis counts from (tests read them)
        self.shown: ContrastCurve | None = None
        self.t_first = 0

    def show_curve(self, uid: int | None, curve: ContrastCurve | None, t_first: int = 0) -> None:
        """Show object ``uid``'s curve (None: say why there is none)."""
        self.shown, self.t_first = curve, int(t_first)
        self.plot.setVisible(curve is not None)
        if curve is None:
            self.curve.setData([], [])
            self.window.hide()
            self.caption.setText(
                "CBW contrast: select an object" if uid is None else
                f"CBW contrast: none for object {uid} (the pipeline has no cbw window stage, or keep_curve is off)"
            )
            return
        ms = (curve.starts_us - self.t_first) / 1000.0
        self.curve.setData(ms, curve.contrast)
        a, b = ((v - self.t_first) / 1000.0 for v in curve.best)
        self.window.setRegion((a, b))
        self.window.show()
        self.caption.setText(f"CBW contrast of object {uid}: window {a:.1f}–{b:.1f} ms "
                             f"(contrast {curve.best_contrast}, T = {curve.window_us / 1000:g} ms)")
