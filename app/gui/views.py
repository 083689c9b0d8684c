"""The picture (zoomable event view with overlays) and the timeline (event rate, cursor, span picker)."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QRectF, Qt, Signal
from PySide6.QtGui import QColor, QPen
from PySide6.QtWidgets import QGraphicsRectItem

from .objects_panel import DECISION_COLOURS, TrackedObject, centre_at

pg.setConfigOptions(imageAxisOrder="row-major", antialias=False)

__all__ = ["EventView", "Timeline", "OVERLAYS"]

#: Overlay switches and their labels.
OVERLAYS = {
    "hot_pixels": "Hot pixels",
    "rois": "ROI boxes",
    "tracks": "Track paths",
    "velocity": "Velocity arrows",
    "ids": "Object ids",
    "decisions": "Classes and decisions",
    "sorter": "Ejection line and nozzles",
}

_VISIBLE = QColor(60, 220, 90)  # ROI wholly inside the sensor
_PARTIAL = QColor(255, 150, 40)  # entering or leaving
_VELOCITY_MS = 10.0  # the arrow shows where the object is 10 ms later


class EventView(pg.GraphicsLayoutWidget):
    """Sensor image with hot pixels, ROI boxes, track paths, velocity arrows and object ids on top."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setBackground((20, 20, 24))
        self.box = self.addViewBox(lockAspect=True, invertY=True, enableMenu=False)
        self.image = pg.ImageItem()
        self.box.addItem(self.image)
        # hollow squares of fixed screen size: a single hot pixel stays visible at any zoom
        self.hot = pg.ScatterPlotItem(symbol="s", size=9, pxMode=True, pen=pg.mkPen(255, 40, 40, width=1.5), brush=None)
        self.hot.setZValue(5)
        self.box.addItem(self.hot)
        self.overlays_on = {k: True for k in OVERLAYS}
        self._rects: list[QGraphicsRectItem] = []
        self._paths: list[pg.PlotDataItem] = []
        self._arrows: list[pg.PlotDataItem] = []
        self._heads: list[pg.ArrowItem] = []
        self._labels: list[pg.TextItem] = []
        self._size: tuple[int, int] | None = None
        # the sorters' ejection lines, nozzle bars and the nozzles firing now
        self._lines: list[pg.PlotDataItem] = []
        self.nozzle_bar = pg.ScatterPlotItem(symbol="s", size=6, pxMode=True, pen=pg.mkPen(200, 200, 200),
                                             brush=pg.mkBrush(60, 60, 60))
        self.nozzle_bar.setZValue(12)
        self.box.addItem(self.nozzle_bar)
        self.firing = pg.ScatterPlotItem(symbol="t1", size=16, pxMode=True, pen=pg.mkPen(255, 255, 255),
                                         brush=pg.mkBrush(255, 60, 60))
        self.firing.setZValue(13)
        self.box.addItem(self.firing)
        self._geometry_key = None
        #: nozzle indices (per sorter) drawn as firing last (tests read it)
        self.firing_nozzles: list[int] = []
        #: What was drawn last: ``(uid, x, y, fully visible)`` per object (tests read it).
        self.drawn_objects: list[tuple[int, float, float, bool]] = []

    def set_image(self, img: np.ndarray, mode: str) -> None:
        if img.dtype == np.uint8:
            levels = (0, 255)
        else:  # e.g. 10- or 16-bit APS frames: stretch to what the type can hold
            info = np.iinfo(img.dtype) if np.issubdtype(img.dtype, np.integer) else None
            levels = (0, float(info.max)) if info is not None else (float(np.nanmin(img)), float(np.nanmax(img)) or 1.0)
        self.image.setImage(img, autoLevels=False, levels=levels)
        size = (img.shape[1], img.shape[0])
        if size != self._size:
            self._size = size
            self._geometry_key = None  # fit the ejection line in again
            self.image.setRect(QRectF(0, 0, size[0], size[1]))
            self.box.setRange(QRectF(0, 0, size[0], size[1]), padding=0.02)

    def set_hot_pixels(self, xy: np.ndarray | None) -> None:
        if xy is None or len(xy) == 0 or not self.overlays_on["hot_pixels"]:
            self.hot.setData([], [])
            return
        self.hot.setData(x=xy[:, 0] + 0.5, y=xy[:, 1] + 0.5)

    def _pool(self, items: list, n: int, make) -> list:
        while len(items) < n:
            it = make()
            self.box.addItem(it)
            items.append(it)
        for k, it in enumerate(items):
            it.setVisible(k < n)
        return items

    def set_objects(self, objects: list[TrackedObject], t_us: int | None) -> None:
        """Draw the objects alive at ``t_us``."""
        self.drawn_objects = []
        objs = objects if t_us is not None else []
        n = len(objs)
        rects = self._pool(self._rects, n if self.overlays_on["rois"] else 0, self._make_rect)
        paths = self._pool(
            self._paths,
            n if self.overlays_on["tracks"] else 0,
            lambda: pg.PlotDataItem(pen=pg.mkPen(255, 255, 255, 160, width=1)),
        )
        arrows = self._pool(
            self._arrows,
            n if self.overlays_on["velocity"] else 0,
            lambda: pg.PlotDataItem(pen=pg.mkPen(255, 80, 220, width=2)),
        )
        heads = self._pool(self._heads, n if self.overlays_on["velocity"] else 0, self._make_head)
        labels = self._pool(
            self._labels,
            n if (self.overlays_on["ids"] or self.overlays_on["decisions"]) else 0,
            lambda: pg.TextItem(color=(255, 255, 255), anchor=(0, 0), fill=(0, 0, 0, 150)),
        )
        for k, o in enumerate(objs):
            s = o.sample
            x, y, vx, vy = centre_at(s, t_us)
            fv = s.fully_visible_us
            full = fv is not None and fv[0] <= t_us <= fv[1]
            colour = _VISIBLE if full else _PARTIAL
            self.drawn_objects.append((o.uid, x, y, full))
            half = s.roi_size / 2
            if self.overlays_on["rois"]:
                r = rects[k]
                r.setRect(QRectF(x - half, y - half, s.roi_size, s.roi_size))
                pen = QPen(colour)
                pen.setWidthF(1.5)
                pen.setCosmetic(True)
                r.setPen(pen)
            if self.overlays_on["tracks"]:
                tr = s.track
                upto = tr[tr[:, 0] <= t_us]
                paths[k].setData(upto[:, 1], upto[:, 2])
            if self.overlays_on["velocity"]:
                ex, ey = x + vx * _VELOCITY_MS, y + vy * _VELOCITY_MS
                arrows[k].setData([x, ex], [y, ey])
                heads[k].setPos(ex, ey)
                # ArrowItem's 0° points left and its angle turns clockwise on screen; the view's y axis points down
                heads[k].setStyle(angle=float(np.degrees(np.arctan2(-vy, -vx))))
                heads[k].setVisible(bool(vx or vy))
            d = o.decision if self.overlays_on["decisions"] else None
            if d is not None and self.overlays_on["rois"]:
                # the box takes the decision's colour: late and unsure objects stand out
                pen = QPen(QColor(*DECISION_COLOURS.get(d.action or "", (255, 255, 255))))
                pen.setWidthF(2.0)
                pen.setCosmetic(True)
                rects[k].setPen(pen)
            if self.overlays_on["ids"] or d is not None:
                lab = labels[k]
                text = f"#{o.uid}" + (f" {o.label}" if o.label else "")
                if d is not None:
                    text += f" {d.label or '?'} {d.confidence:.2f}" + (f" {d.action}" if d.action else "")
                    colour = QColor(*DECISION_COLOURS.get(d.action or "", (255, 255, 255)))
                lab.setText(text)
                lab.setColor(colour)
                # inside the box's top-left corner, kept on the sensor when the box sticks out of it
                w, h = self._size or (0, 0)
                lab.setPos(min(max(x - half, 0.0), max(w - 20.0, 0.0)), min(max(y - half, 0.0), max(h - 8.0, 0.0)))
            elif k < len(labels):
                labels[k].setText("")

    def set_sorters(self, sorters: list[dict], firing: list[tuple[int, tuple[int, ...]]]) -> None:
        """Draw each sorter's ejection line and nozzle bar; ``firing``: ``(sorter index, nozzles)`` open now."""
        on = self.overlays_on["sorter"]
        lines = self._pool(self._lines, len(sorters) if on else 0,
                           lambda: pg.PlotDataItem(pen=pg.mkPen(255, 200, 60, width=2, style=Qt.DashLine)))
        self.firing_nozzles = []
        if not on or not sorters:
            self.nozzle_bar.setData([], [])
            self.firing.setData([], [])
            return
        bars, fire = [], []
        for k, g in enumerate(sorters):
            lines[k].setData([g["p0"][0], g["p1"][0]], [g["p0"][1], g["p1"][1]])
            bars.append(g["nozzles"])
        for k, nozzles in firing:
            bar = sorters[k]["nozzles"]
            for j in nozzles:
                if 0 <= j < len(bar):
                    fire.append(bar[j])
                    self.firing_nozzles.append(int(j))
        pts = np.concatenate(bars)
        key = (pts.shape, float(pts.sum()))
        if key != self._geometry_key:  # the bar moves only when a sorter is edited
            self._geometry_key = key
            self.nozzle_bar.setData(x=pts[:, 0], y=pts[:, 1])
            self._fit_sorters(pts)
        f = np.asarray(fire).reshape(-1, 2)
        self.firing.setData(x=f[:, 0], y=f[:, 1])

    def _fit_sorters(self, pts: np.ndarray) -> None:
        """Show the sensor and the ejection line (it often lies past the edge of the view)."""
        if self._size is None:
            return
        w, h = self._size
        x0, y0 = min(0.0, float(pts[:, 0].min())), min(0.0, float(pts[:, 1].min()))
        x1, y1 = max(float(w), float(pts[:, 0].max())), max(float(h), float(pts[:, 1].max()))
        self.box.setRange(QRectF(x0, y0, x1 - x0, y1 - y0), padding=0.03)

    def _make_head(self) -> pg.ArrowItem:
        a = pg.ArrowItem(
            headLen=14, headWidth=10, tailLen=0, pen=pg.mkPen(255, 80, 220), brush=pg.mkBrush(255, 80, 220)
        )
        a.setZValue(11)
        return a

    def _make_rect(self) -> QGraphicsRectItem:
        r = QGraphicsRectItem()
        r.setZValue(10)
        return r


class Timeline(pg.PlotWidget):
    """Event rate over the recording, a cursor at the displayed time, and an optional span picker.

    Signals
    -------
    seek_requested(int)
        The user clicked or dragged the cursor: time in µs.
    span_changed(float, float)
        The span picker moved: seconds after the first event.
    """

    seek_requested = Signal(int)
    span_changed = Signal(float, float)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setBackground((20, 20, 24))
        self.setMouseEnabled(x=False, y=False)
        self.setMenuEnabled(False)
        self.hideButtons()
        self.setLabel("bottom", "time", units="s")
        self.setLabel("left", "rate", units="ev/s")
        self.getPlotItem().getAxis("left").setWidth(50)
        self.curve = self.plot([], [], pen=pg.mkPen(120, 200, 255), fillLevel=0, brush=(60, 120, 200, 90))
        self.cursor = pg.InfiniteLine(0, movable=True, pen=pg.mkPen(255, 220, 60, width=2))
        self.cursor.sigDragged.connect(lambda line: self._seek_s(line.value()))
        self.addItem(self.cursor)
        self.region = pg.LinearRegionItem((0, 1), brush=(80, 255, 120, 50))
        self.region.setZValue(-5)
        self.region.hide()
        self.region.sigRegionChanged.connect(lambda r: self.span_changed.emit(*r.getRegion()))
        self.addItem(self.region)
        self.t_first: int | None = None
        self.duration_s = 0.0
        self.scene().sigMouseClicked.connect(self._clicked)

    def set_rate(self, t_first: int, bin_us: int, counts: np.ndarray) -> None:
        """Show events per bin as a rate; rebinned to at most 2000 points."""
        self.t_first = t_first
        counts = np.asarray(counts, np.float64)
        group = max(1, int(np.ceil(len(counts) / 2000)))
        if group > 1:
            pad = (-len(counts)) % group
            counts = np.concatenate([counts, np.zeros(pad)]).reshape(-1, group).sum(axis=1)
        width_s = bin_us * group / 1e6
        t = np.arange(len(counts) + 1) * width_s
        self.curve.setData(t, counts / width_s, stepMode="center")
        self.duration_s = len(counts) * width_s
        self.setXRange(0, max(self.duration_s, 1e-3), padding=0.01)

    def set_time(self, t_us: int | None) -> None:
        if t_us is None or self.t_first is None:
            return
        self.cursor.blockSignals(True)
        self.cursor.setValue((t_us - self.t_first) / 1e6)
        self.cursor.blockSignals(False)

    def _seek_s(self, s: float) -> None:
        if self.t_first is not None:
            self.seek_requested.emit(int(self.t_first + max(0.0, s) * 1e6))

    def _clicked(self, ev) -> None:
        if ev.button() != Qt.LeftButton:
            return
        p = self.getPlotItem().vb.mapSceneToView(ev.scenePos())
        self._seek_s(p.x())

    def show_span(self, a_s: float, b_s: float) -> None:
        self.region.setRegion((a_s, b_s))
        self.region.show()

    def hide_span(self) -> None:
        self.region.hide()
