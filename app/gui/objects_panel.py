"""The objects dock: every object the tracker handed on, its thumbnail, its label; export as a data set.

Seeking makes the tracker run over the same stretch again and hand on the
same objects once more, so :class:`ObjectStore` recognises a returning object
(same end time within a few ms, same place) and keeps its number and label.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path

import numpy as np
from PySide6.QtCore import QAbstractTableModel, QModelIndex, Qt, Signal
from PySide6.QtGui import QColor, QImage, QPixmap
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QFileDialog,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QPushButton,
    QTableView,
    QVBoxLayout,
    QWidget,
)

from evsort.inspection.errors import EvsortError
from evsort.inspection.objects import ObjectSample
from evsort.inspection.render import object_image_rgb

__all__ = ["TrackedObject", "ObjectStore", "ObjectTableModel", "ObjectsPanel", "centre_at"]

#: Two samples ending this close in time (and place) are the same object seen again.
SAME_END_US = 5_000
THUMB_PX = 48


def centre_at(sample: ObjectSample, t_us: float) -> tuple[float, float, float, float]:
    """ROI centre and velocity (px/ms) of ``sample`` at ``t_us``, interpolated along its track."""
    tr = sample.track
    if tr.shape[0] == 0:
        return float("nan"), float("nan"), 0.0, 0.0
    t = tr[:, 0]
    return tuple(float(np.interp(t_us, t, tr[:, k])) for k in (1, 2, 3, 4))  # type: ignore[return-value]


@dataclasses.dataclass
class TrackedObject:
    """One object in the store: a number shown to the user, the latest sample, the label given.

    ``thumb`` is a small RGB picture of its ROI events, made when it arrives, so
    the table keeps it after the events themselves were let go (see :class:`ObjectStore`).
    """

    uid: int
    sample: ObjectSample
    label: str | None = None
    size_px: tuple[int, int] = (0, 0)
    n_events: int = 0
    thumb: np.ndarray | None = None
    events_dropped: bool = False
    #: the classifier's (and sorter's) verdict, once made
    decision: object | None = None

    @property
    def jump_time_us(self) -> int:
        """Where clicking the object seeks: the middle of its fully visible span (else of its life)."""
        s = self.sample
        a, b = s.fully_visible_us if s.fully_visible_us is not None else (s.t_start_us, s.t_end_us)
        return int((a + b) // 2)


def _extent(sample: ObjectSample) -> tuple[int, int]:
    ev = sample.events
    if len(ev) < 4:
        return 0, 0
    xs = np.percentile(ev.x, (5, 95))
    ys = np.percentile(ev.y, (5, 95))
    return int(round(xs[1] - xs[0])) + 1, int(round(ys[1] - ys[0])) + 1


def thumbnail_rgb(sample: ObjectSample, px: int = THUMB_PX) -> np.ndarray:
    """``(px, px, 3)`` uint8: the object's ROI events (all its life) in polarity colours, nearest-neighbour scaled."""
    n = sample.roi_size
    rgb = object_image_rgb(sample)
    idx = (np.arange(px) * n) // px
    return np.ascontiguousarray(rgb[idx][:, idx])


class ObjectStore:
    """The objects of one recording, in order of appearance.

    Parameters
    ----------
    max_events : int
        Events of all stored samples kept in memory at most (~13 bytes each).
        Beyond it the oldest *unlabelled* objects let their events go (their
        row, track and thumbnail stay); seeking over them again brings them back.
    """

    def __init__(self, max_events: int = 20_000_000):
        self.objects: list[TrackedObject] = []
        self._next = 1
        self.max_events = int(max_events)
        self.held_events = 0

    def __len__(self) -> int:
        return len(self.objects)

    def clear(self) -> None:
        self.objects.clear()
        self._next = 1
        self.held_events = 0

    def find(self, s: ObjectSample) -> TrackedObject | None:
        """The stored object ``s`` is a second sighting of, if any."""
        for o in self.objects:
            q = o.sample
            if abs(q.t_end_us - s.t_end_us) > SAME_END_US:
                continue
            t = min(q.t_end_us, s.t_end_us)
            ax, ay, _, _ = centre_at(q, t)
            bx, by, _, _ = centre_at(s, t)
            if np.hypot(ax - bx, ay - by) <= max(q.roi_size, s.roi_size) / 3:
                return o
        return None

    def add(self, sample: ObjectSample) -> tuple[TrackedObject, bool]:
        """Add a sample, or refresh the object it is a second sighting of; (object, whether it is new)."""
        o = self.find(sample)
        if o is not None:
            if sample.n_events >= o.n_events or o.events_dropped:  # a run from further back saw more of it
                self.held_events += sample.n_events - len(o.sample.events)
                o.sample = sample
                o.n_events = sample.n_events
                o.size_px = _extent(sample)
                o.thumb = thumbnail_rgb(sample)
                o.events_dropped = False
                self._keep_budget(o)
            return o, False
        o = TrackedObject(self._next, sample, sample.label, _extent(sample), sample.n_events, thumbnail_rgb(sample))
        self._next += 1
        self.objects.append(o)
        self.held_events += sample.n_events
        self._keep_budget(o)
        return o, True

    def _keep_budget(self, keep: TrackedObject) -> None:
        for o in self.objects:
            if self.held_events <= self.max_events:
                return
            if o is keep or o.label or o.events_dropped:
                continue
            s = o.sample
            self.held_events -= len(s.events)
            o.sample = dataclasses.replace(s, events=s.events[:0], frames=None)
            o.events_dropped = True

    def at(self, t_us: int) -> list[TrackedObject]:
        """Objects alive at ``t_us``."""
        return [o for o in self.objects if o.sample.t_start_us <= t_us <= o.sample.t_end_us]

    def labelled(self) -> list[TrackedObject]:
        return [o for o in self.objects if o.label]

    def export(self, path, class_names: list[str] | None = None, *, source: str | None = None) -> int:
        """Write the labelled objects as an object data set (:class:`ObjectDatasetWriter`); return how many.

        Raises
        ------
        ConfigError
            No labelled object, or labelled objects of several ROI sizes.
        """
        from evsort.datasets.objects_h5 import ObjectDatasetWriter
        from evsort.inspection.errors import ConfigError

        todo = self.labelled()
        if not todo:
            raise ConfigError("no labelled object to export: select objects and press 1-9 to label them")
        gone = [o.uid for o in todo if o.events_dropped]
        if gone:
            raise ConfigError(
                f"objects {', '.join(map(str, gone[:10]))}{' ...' if len(gone) > 10 else ''} were labelled after "
                "their events were let go (memory limit): seek over them once more, then export"
            )
        sizes = Counter(o.sample.roi_size for o in todo)
        if len(sizes) > 1:
            raise ConfigError(
                f"labelled objects have several ROI sizes ({', '.join(map(str, sizes))}); a data set holds one"
            )
        first = todo[0].sample
        names = list(class_names or [])
        for o in todo:
            if o.label not in names:
                names.append(o.label)
        generator = {"tool": "evsort gui", "source": source, "labelled_by": "user"}
        with ObjectDatasetWriter(path, first.roi_size, first.sensor_size, class_names=names, generator=generator) as w:
            for o in todo:
                w.append(dataclasses.replace(o.sample, label=o.label, source=o.sample.source or source))
        return len(todo)


def _pixmap(rgb: np.ndarray) -> QPixmap:
    h, w = rgb.shape[:2]
    return QPixmap.fromImage(QImage(rgb.data, w, h, 3 * w, QImage.Format_RGB888).copy())


#: colours of the sorter's actions, shared with the view's overlays
DECISION_COLOURS = {
    "eject": (70, 200, 255),
    "pass": (60, 220, 90),
    "unsure": (255, 220, 40),
    "late": (255, 70, 70),
    "off_bar": (200, 120, 255),
    "no_crossing": (160, 160, 160),
}
ANY = "(any)"


class ObjectTableModel(QAbstractTableModel):
    COLUMNS = ("", "id", "label", "start [ms]", "end [ms]", "fully visible [ms]", "events", "size [px]",
               "class", "confidence", "decision", "fires [ms]")

    def __init__(self, store: ObjectStore, parent=None):
        super().__init__(parent)
        self.store = store
        self.t_first = 0
        self._thumbs: dict[int, tuple[int, QPixmap]] = {}  # uid -> (id of its thumb array, pixmap)

    def rowCount(self, parent=QModelIndex()) -> int:
        return 0 if parent.isValid() else len(self.store)

    def columnCount(self, parent=QModelIndex()) -> int:
        return len(self.COLUMNS)

    def headerData(self, section, orientation, role=Qt.DisplayRole):
        if role == Qt.DisplayRole and orientation == Qt.Horizontal:
            return self.COLUMNS[section]
        return None

    def _ms(self, t) -> str:
        return f"{(t - self.t_first) / 1000:.1f}"

    def data(self, index, role=Qt.DisplayRole):
        if not index.isValid():
            return None
        o = self.store.objects[index.row()]
        s = o.sample
        c = index.column()
        if role == Qt.DecorationRole and c == 0:
            if o.thumb is None:
                return None
            key = id(o.thumb)
            hit = self._thumbs.get(o.uid)
            if hit is None or hit[0] != key:
                hit = (key, _pixmap(o.thumb))
                self._thumbs[o.uid] = hit
            return hit[1]
        if role == Qt.DisplayRole:
            if c == 1:
                return str(o.uid)
            if c == 2:
                return o.label or ""
            if c == 3:
                return self._ms(s.t_start_us)
            if c == 4:
                return self._ms(s.t_end_us)
            if c == 5:
                fv = s.fully_visible_us
                return f"{self._ms(fv[0])}–{self._ms(fv[1])}" if fv else "never"
            if c == 6:
                return str(o.n_events) + (" (not in memory)" if o.events_dropped else "")
            if c == 7:
                return f"{o.size_px[0]}×{o.size_px[1]}"
            d = o.decision
            if d is not None:
                if c == 8:
                    return d.label or "(unsure)"
                if c == 9:
                    return f"{d.confidence:.2f}"
                if c == 10:
                    return d.action or ""
                if c == 11:
                    return self._ms(d.actuate_at_us) if d.actuate_at_us is not None else ""
        if role == Qt.ForegroundRole and c == 10 and o.decision is not None:
            colour = DECISION_COLOURS.get(o.decision.action or "")
            return QColor(*colour) if colour else None
        if role == Qt.SizeHintRole and c == 0:
            from PySide6.QtCore import QSize

            return QSize(THUMB_PX + 4, THUMB_PX + 4)
        return None

    def refresh(self) -> None:
        self.beginResetModel()
        self.endResetModel()

    def row_changed(self, row: int) -> None:
        self.dataChanged.emit(self.index(row, 0), self.index(row, self.columnCount() - 1))


class ObjectsPanel(QWidget):
    """Table of objects, class names for the keys 1–9, export.

    Signals
    -------
    jump_requested(int)
        Seek the player to this time (µs): an object was clicked.
    """

    jump_requested = Signal(int)
    labels_changed = Signal()

    def __init__(self, store: ObjectStore | None = None, parent=None):
        super().__init__(parent)
        self.store = store or ObjectStore()
        self.source: str | None = None
        self.model = ObjectTableModel(self.store)
        lay = QVBoxLayout(self)
        row = QHBoxLayout()
        row.addWidget(QLabel("Classes (keys 1–9):"))
        self.classes_edit = QLineEdit("good, bad")
        self.classes_edit.setObjectName("classes_edit")
        self.classes_edit.setToolTip(
            "Comma-separated class names; key 1 labels the selected objects with the first, 0 clears"
        )
        row.addWidget(self.classes_edit, 1)
        lay.addLayout(row)
        filters = QHBoxLayout()
        filters.addWidget(QLabel("Show class:"))
        self.class_filter = QComboBox()
        self.class_filter.setObjectName("class_filter")
        self.class_filter.addItem(ANY)
        filters.addWidget(self.class_filter, 1)
        filters.addWidget(QLabel("decision:"))
        self.decision_filter = QComboBox()
        self.decision_filter.setObjectName("decision_filter")
        self.decision_filter.addItems([ANY, *DECISION_COLOURS])
        filters.addWidget(self.decision_filter, 1)
        self.class_filter.currentTextChanged.connect(lambda _: self.apply_filters())
        self.decision_filter.currentTextChanged.connect(lambda _: self.apply_filters())
        lay.addLayout(filters)
        self.table = QTableView()
        self.table.setObjectName("objects_table")
        self.table.setModel(self.model)
        self.table.setSelectionBehavior(QAbstractItemView.SelectRows)
        self.table.setEditTriggers(QAbstractItemView.NoEditTriggers)
        self.table.verticalHeader().setDefaultSectionSize(THUMB_PX + 4)
        self.table.verticalHeader().hide()
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.Interactive)
        self.table.horizontalHeader().setStretchLastSection(True)
        self.table.clicked.connect(self._clicked)
        lay.addWidget(self.table, 1)
        bottom = QHBoxLayout()
        self.summary = QLabel("no objects yet")
        bottom.addWidget(self.summary, 1)
        export = QPushButton("Export labelled…")
        export.clicked.connect(self._export_dialog)
        bottom.addWidget(export)
        lay.addLayout(bottom)
        self.message = QLabel()
        self.message.setWordWrap(True)
        self.message.setObjectName("objects_message")
        lay.addWidget(self.message)

    @property
    def class_names(self) -> list[str]:
        return [c.strip() for c in self.classes_edit.text().split(",") if c.strip()]

    def set_t_first(self, t_first: int | None) -> None:
        self.model.t_first = t_first or 0
        self.model.refresh()

    def add_samples(self, samples) -> int:
        """Take objects the tracker handed on; return how many were new."""
        new = 0
        for s in samples:
            seen = self.store.find(s)
            if seen is None:
                # row by row, not a model reset: a reset re-measures every row of a long table
                n = len(self.store)
                self.model.beginInsertRows(QModelIndex(), n, n)
                self.store.add(s)
                self.model.endInsertRows()
                new += 1
            else:
                self.store.add(s)
                self.model.row_changed(self.store.objects.index(seen))
        if samples:
            self._update_summary()
            if new and (self.class_filter.currentText() != ANY or self.decision_filter.currentText() != ANY):
                self.apply_filters()
            if new and len(self.store) - new <= 20:  # fit the columns to the first rows, then leave them to the user
                self.table.resizeColumnsToContents()
        return new

    def clear(self) -> None:
        self.store.clear()
        self.model.refresh()
        self._update_summary()

    def add_decisions(self, pairs) -> int:
        """Attach the classifier's decisions to their objects; return how many found their object."""
        found = 0
        for sample, d in pairs:
            o = self.store.find(sample) if sample is not None else None
            if o is None:
                continue
            o.decision = d
            found += 1
            row = self.store.objects.index(o)
            self.model.row_changed(row)
            if d.label and self.class_filter.findText(d.label) < 0:
                self.class_filter.addItem(d.label)
        if found:
            self.apply_filters()
        return found

    def row_shown(self, o: TrackedObject) -> bool:
        """Whether the filters let object ``o`` through."""
        want_class, want_action = self.class_filter.currentText(), self.decision_filter.currentText()
        d = o.decision
        if want_class != ANY and (d is None or d.label != want_class):
            return False
        if want_action != ANY and (d is None or d.action != want_action):
            return False
        return True

    def apply_filters(self) -> None:
        for row, o in enumerate(self.store.objects):
            self.table.setRowHidden(row, not self.row_shown(o))

    def _update_summary(self) -> None:
        n = len(self.store)
        counts = Counter(o.label for o in self.store.objects if o.label)
        lab = ", ".join(f"{k}: {v}" for k, v in counts.items())
        self.summary.setText(f"{n} objects" + (f"; labelled {lab}" if lab else ""))

    def _clicked(self, index) -> None:
        if index.isValid():
            self.jump_requested.emit(self.store.objects[index.row()].jump_time_us)

    def selected_rows(self) -> list[int]:
        return sorted({i.row() for i in self.table.selectionModel().selectedRows()})

    def label_selected(self, key: int) -> None:
        """Key ``1``–``9``: give the selected objects that class; ``0``: clear their label."""
        names = self.class_names
        if key == 0:
            label = None
        elif 1 <= key <= len(names):
            label = names[key - 1]
        else:
            self.message.setText(f"key {key} has no class: name at least {key} classes")
            return
        rows = self.selected_rows()
        for r in rows:
            self.store.objects[r].label = label
            self.model.row_changed(r)
        self._update_summary()
        if rows:
            self.table.resizeColumnToContents(2)
        self.labels_changed.emit()
        if rows:
            self.message.setText(
                f"labelled {len(rows)} object(s) as {label!r}" if label else f"cleared {len(rows)} label(s)"
            )

    def export(self, path) -> int | None:
        try:
            n = self.store.export(path, self.class_names, source=self.source)
        except EvsortError as e:
            self.message.setText(str(e))
            return None
        self.message.setText(f"exported {n} labelled objects to {path}")
        return n

    def _export_dialog(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Export labelled objects", "objects.h5", "Object data sets (*.h5)")
        if path:
            self.export(Path(path))
