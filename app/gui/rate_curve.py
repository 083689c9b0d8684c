"""The timeline's event-rate curve: one filled step outline, drawn with a single path.

pyqtgraph's ``PlotCurveItem`` with a fill and ``stepMode`` cuts the fill into
dozens of sub-paths and builds them again on every paint after new data: ~11 ms
of the UI thread per update of a 2000-bin curve (offscreen, 2-core AMD EPYC,
load ~4), and the timeline is updated once a second while the recording is
scanned. Here the outline is one ``QPolygonF`` made with numpy when the data
change, and a paint fills and strokes it in one call.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QRectF
from PySide6.QtGui import QPainterPath

__all__ = ["RateCurve", "step_outline"]


def step_outline(edges: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(x, y)`` of the closed outline of a step curve: ``values[i]`` over ``edges[i]..edges[i+1]``, from 0 to 0."""
    n = len(values)
    x = np.repeat(np.asarray(edges, np.float64), 2)  # e0 e0 e1 e1 ... en en
    y = np.zeros(2 * n + 2)
    y[1:-1] = np.repeat(np.asarray(values, np.float64), 2)  # 0 v0 v0 v1 v1 ... v(n-1) v(n-1) 0
    return x, y


class RateCurve(pg.GraphicsObject):
    """A filled step curve (``edges``: ``n + 1`` bin edges, ``values``: ``n`` heights) in view coordinates."""

    def __init__(self, pen, brush):
        super().__init__()
        self._pen = pg.mkPen(pen)
        self._brush = pg.mkBrush(brush)
        self._path = QPainterPath()
        self._rect = QRectF()
        self._edges = np.zeros(0)
        self._values = np.zeros(0)

    def set_data(self, edges: np.ndarray, values: np.ndarray) -> None:
        self._edges, self._values = np.asarray(edges, np.float64), np.asarray(values, np.float64)
        path = QPainterPath()
        if len(self._values):
            path.addPolygon(pg.functions.arrayToQPolygonF(*step_outline(self._edges, self._values)))
        self.prepareGeometryChange()
        self._path = path
        self._rect = path.boundingRect()
        self.update()

    def getData(self) -> tuple[np.ndarray, np.ndarray]:
        """``(bin edges, values)`` as last set (the name pyqtgraph's curves use)."""
        return self._edges, self._values

    def boundingRect(self) -> QRectF:
        return QRectF(self._rect)

    def paint(self, painter, option, widget=None) -> None:
        painter.setPen(self._pen)
        painter.setBrush(self._brush)
        painter.drawPath(self._path)
