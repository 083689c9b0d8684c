"""The picture (zoomable event view with overlays) and the timeline (event rate, cursor, span picker)."""

from __future__ import annotations

import time

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QRectF, Qt, QTimer, Signal
from PySide6.QtGui import QColor, QPen
from PySide6.QtWidgets import QGraphicsItem, QGraphicsRectItem

from .frame_image import FrameItem, to_rgb32
from .objects_panel import DECISION_COLOURS, TrackedObject, centre_at
from .rate_curve import RateCurve

pg.setConfigOptions(imageAxisOrder="row-major", antialias=False)

__all__ = ["EventView", "Timeline", "OVERLAYS", "CURSOR_S"]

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
        self.image = FrameItem()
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
        self._hot_xy: np.ndarray | None = None  # the hot pixels drawn now
        #: nozzle indices (per sorter) drawn as firing last (tests read it)
        self.firing_nozzles: list[int] = []
        #: What was drawn last: ``(uid, x, y, fully visible)`` per object (tests read it).
        self.drawn_objects: list[tuple[int, float, float, bool]] = []

    def set_image(self, img: np.ndarray, mode: str, rgb32: np.ndarray | None = None) -> None:
        """Show a picture of the view ``mode``; ``rgb32``: the same as :func:`to_rgb32` made it (the player does)."""
        pixels = rgb32 if rgb32 is not None else to_rgb32(img)
        self.image.set_pixels(pixels)
        size = (pixels.shape[1], pixels.shape[0])
        if size != self._size:
            self._size = size
            self._geometry_key = None  # fit the ejection line in again
            self.box.setRange(QRectF(0, 0, size[0], size[1]), padding=0.02)

    def set_hot_pixels(self, xy: np.ndarray | None) -> None:
        if xy is None or len(xy) == 0 or not self.overlays_on["hot_pixels"]:
            xy = np.zeros((0, 2))
        xy = np.asarray(xy, np.float64)
        if self._hot_xy is not None and np.array_equal(xy, self._hot_xy):
            return  # the same pixels as the last frame: nothing to lay out again
        self._hot_xy = xy
        self.hot.setData(x=xy[:, 0] + 0.5, y=xy[:, 1] + 0.5)
        # an empty scatter still costs a paint of its own every frame (~1 ms): hidden, it costs none
        self.hot.setVisible(len(xy) > 0)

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
            self.nozzle_bar.setVisible(False)
            self._geometry_key = None  # drawn again when a sorter comes back
            self._show_firing(np.zeros((0, 2)))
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
            self.nozzle_bar.setVisible(True)
            self._fit_sorters(pts)
        self._show_firing(np.asarray(fire, np.float64).reshape(-1, 2))

    def _show_firing(self, xy: np.ndarray) -> None:
        """Markers on the nozzles open now; hidden when none is (an empty scatter still costs a paint)."""
        if len(xy) or self.firing.isVisible():
            self.firing.setData(x=xy[:, 0], y=xy[:, 1])
        self.firing.setVisible(len(xy) > 0)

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


#: Shortest time between two moves of the timeline's cursor while frames arrive (s). Every move repaints the
#: timeline, in the same event-loop pass as the event view; at 30 frames/s the timeline's paints were a third
#: of the UI thread's painting in `evsort bench gui` (7.7 ms each, up to 45 ms, on a 2-core AMD EPYC).
CURSOR_S = 0.2


#: round values of an axis's end (× 10^k): coarse for time (the scan's growing length), finer for the rate
TIME_STEPS = (1.0, 2.0, 5.0, 10.0)
RATE_STEPS = (1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)


def round_up(v: float, steps: tuple[float, ...] = TIME_STEPS) -> float:
    """The least of ``steps`` × 10^k at or above ``v`` (1 for ``v <= 0``)."""
    if v <= 0:
        return 1.0
    k = np.floor(np.log10(v))
    for m in steps:
        if m * 10.0**k >= v * (1 - 1e-12):
            return float(m * 10.0**k)
    return float(10.0 ** (k + 1))


class Timeline(pg.PlotWidget):
    """Event rate over the recording, a cursor at the displayed time, and an optional span picker.

    The cursor follows the displayed time at most every :data:`CURSOR_S` (a later time waits for a
    single-shot timer, so the cursor always ends where the player stopped); the rate curve is drawn
    from a cached picture and the rate axis is set with the curve, so a cursor move repaints little.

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
        self.curve = RateCurve(pg.mkPen(120, 200, 255), (60, 120, 200, 90))
        # a cursor move repaints the strip under it: from the cache, not by filling the whole curve again
        self.curve.setCacheMode(QGraphicsItem.DeviceCoordinateCache)
        self.addItem(self.curve)
        self.getPlotItem().vb.disableAutoRange()  # set_rate sets both ranges: no bounds search per cursor move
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
        self._ranges: tuple | None = None  # (x range, y range) last set
        #: the recording's length (s) where its reader knows it before the scan, else None
        self.known_duration_s: float | None = None
        self.scene().sigMouseClicked.connect(self._clicked)
        self._cursor_t: int | None = None  # the displayed time the cursor is to show
        self._cursor_moved_at = float("-inf")
        self._cursor_timer = QTimer(self)
        self._cursor_timer.setSingleShot(True)
        self._cursor_timer.timeout.connect(self._move_cursor)

    def set_rate(self, t_first: int, bin_us: int, counts: np.ndarray, *, partial: bool = False) -> None:
        """Show events per bin as a rate; rebinned to at most 2000 points.

        ``partial``: the part of the recording read so far. Its time axis then ends at the
        recording's length where its header tells it (:attr:`known_duration_s`), else at a round
        length past the part (:data:`TIME_STEPS`), so the axis is laid out again only now and then
        while the scan goes on, not on every update; the rate axis always ends at a round value
        (:data:`RATE_STEPS`).
        """
        self.t_first = t_first
        counts = np.asarray(counts, np.float64)
        group = max(1, int(np.ceil(len(counts) / 2000)))
        if group > 1:
            pad = (-len(counts)) % group
            counts = np.concatenate([counts, np.zeros(pad)]).reshape(-1, group).sum(axis=1)
        width_s = bin_us * group / 1e6
        rate = counts / width_s
        self.curve.set_data(np.arange(len(counts) + 1) * width_s, rate)
        self.duration_s = len(counts) * width_s
        x_end = max(self.duration_s, 1e-3)
        if self.known_duration_s:  # the whole length is known: the axis stays put while the scan fills it
            x_end = self.known_duration_s
        elif partial:
            x_end = round_up(x_end)
        self._set_range((0, x_end), (0, round_up(float(rate.max(initial=0.0)), RATE_STEPS)))
        if self._cursor_t is not None:
            self._move_cursor()

    def _set_range(self, x: tuple[float, float], y: tuple[float, float]) -> None:
        """Set the view's ranges, only where they change (each change lays out and draws that axis again)."""
        if (x, y) != self._ranges:
            self._ranges = (x, y)
            self.getPlotItem().vb.setRange(xRange=x, yRange=y, padding=0.01)

    def set_time(self, t_us: int | None) -> None:
        """Put the cursor at ``t_us`` now, or within :data:`CURSOR_S` of its last move."""
        if t_us is None:
            return
        self._cursor_t = int(t_us)
        wait_s = self._cursor_moved_at + CURSOR_S - time.perf_counter()
        if wait_s <= 0:
            self._move_cursor()
        elif not self._cursor_timer.isActive():
            self._cursor_timer.start(int(wait_s * 1000) + 1)

    def cursor_s(self) -> float:
        """Where the cursor stands: seconds after the first event."""
        return float(self.cursor.value())

    def _move_cursor(self) -> None:
        self._cursor_timer.stop()
        if self._cursor_t is None or self.t_first is None:
            return
        self._cursor_moved_at = time.perf_counter()
        self.cursor.blockSignals(True)
        self.cursor.setValue((self._cursor_t - self.t_first) / 1e6)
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
