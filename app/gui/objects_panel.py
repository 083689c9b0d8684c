"""The objects dock: every object the tracker handed on, its thumbnail, its label; export as a data set.

Seeking makes the tracker run over the same stretch again and hand on the
same objects once more, so :class:`ObjectStore` recognises a returning object
(same end time within a few ms, same place) and keeps its number and label.
It finds it through an index of end times, and the objects alive at a time
through an index of life spans, so neither costs more on an hour of objects.
"""

from __future__ import annotations

import dataclasses
import os
import zlib
from collections import Counter
from pathlib import Path

import numpy as np
from PySide6.QtCore import QAbstractTableModel, QModelIndex, Qt, QThread, Signal
from PySide6.QtGui import QColor, QImage, QPixmap
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QFileDialog,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QProgressBar,
    QPushButton,
    QTableView,
    QVBoxLayout,
    QWidget,
)

from evsort.inspection.errors import EvsortError
from evsort.inspection.object_record import ObjectRecord
from evsort.inspection.objects import ObjectSample
from evsort.inspection.playback import WARMUP_US
from evsort.inspection.render import object_image_rgb

from .contrast_plot import ContrastCurve, ContrastPlot, compact_curve

__all__ = ["TrackedObject", "ObjectStore", "ObjectTableModel", "ObjectsPanel", "ExportThread", "centre_at"]

#: Two samples ending this close in time (and place) are the same object seen again.
SAME_END_US = 5_000
THUMB_PX = 48
#: Track rows each object's record keeps at most (overlays, recognising a returning object).
GUI_TRACK_POINTS = 64
#: Stream time read past an object's end when its events are read back, so the tracker ends and hands it on.
READ_BACK_TAIL_US = 100_000
#: Thumbnails converted to pixmaps and kept for the table at most.
PIXMAP_CACHE = 512
#: Stream time per bucket of the store's index of life spans (:meth:`ObjectStore.at`): a few objects live in each.
SPAN_BUCKET_US = 50_000


def centre_at(sample: ObjectSample, t_us: float) -> tuple[float, float, float, float]:
    """ROI centre and velocity (px/ms) of ``sample`` at ``t_us``, interpolated along its track."""
    tr = sample.track
    if tr.shape[0] == 0:
        return float("nan"), float("nan"), 0.0, 0.0
    t = tr[:, 0]
    return tuple(float(np.interp(t_us, t, tr[:, k])) for k in (1, 2, 3, 4))  # type: ignore[return-value]


@dataclasses.dataclass(slots=True)
class TrackedObject:
    """One object in the store: a number shown to the user, its record, the label given.

    ``record`` (an :class:`ObjectRecord`: times, spans, a bounded track) and the
    thumbnail (a small RGB picture of its ROI events, made when it arrives; kept
    zlib-compressed, ``thumb`` unpacks it) stay as long as the object is listed.
    ``held`` is the full sample with its events while the store's event budget
    allows (see :class:`ObjectStore`); without it, the events are read back from
    the recording when asked (:meth:`ObjectStore.read_back`).
    """

    uid: int
    record: ObjectRecord
    label: str | None = None
    size_px: tuple[int, int] = (0, 0)
    n_events: int = 0
    #: the thumbnail's pixels, zlib-compressed (a dark picture with a blob: ~6.9 kB raw, ~0.6 kB packed)
    thumb_z: bytes | None = None
    held: ObjectSample | None = None
    #: the classifier's (and sorter's) verdict, once made
    decision: object | None = None
    #: the CBW window stage's contrast curve (a small copy: it outlives the held sample)
    contrast: ContrastCurve | None = None

    @property
    def thumb(self) -> np.ndarray | None:
        """The thumbnail, ``(THUMB_PX, THUMB_PX, 3)`` uint8 (unpacked on each call), or None."""
        if self.thumb_z is None:
            return None
        return np.frombuffer(zlib.decompress(self.thumb_z), np.uint8).reshape(THUMB_PX, THUMB_PX, 3)

    @property
    def sample(self) -> ObjectSample | ObjectRecord:
        """What the overlays read (times, fully-visible span, track, ROI): the held sample, else the record."""
        return self.held if self.held is not None else self.record

    @property
    def events_dropped(self) -> bool:
        """Whether the object's events are not in memory (read back to export it)."""
        return self.held is None

    @property
    def jump_time_us(self) -> int:
        """Where clicking the object seeks: the middle of its fully visible span (else of its life)."""
        s = self.record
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


def _packed_thumbnail(sample: ObjectSample) -> bytes:
    # level 1: as small as level 6 on these pictures within a few %, at a third of the time
    return zlib.compress(thumbnail_rgb(sample).tobytes(), 1)


def _same_object(q, s) -> bool:
    """Whether ``s`` (a sample or record) is a second sighting of ``q``: same end time within a few ms, same place."""
    if abs(q.t_end_us - s.t_end_us) > SAME_END_US:
        return False
    t = min(q.t_end_us, s.t_end_us)
    ax, ay, _, _ = centre_at(q, t)
    bx, by, _, _ = centre_at(s, t)
    return bool(np.hypot(ax - bx, ay - by) <= max(q.roi_size, s.roi_size) / 3)


class ObjectStore:
    """The objects of one recording, in order of appearance.

    Every object keeps its :class:`ObjectRecord`, a compressed thumbnail and its
    decision (~4 kB, ~7 kB with a CBW contrast curve); the full samples with their events
    are held only within an event budget, the most recently seen first, so memory
    does not grow with the recording's length beyond that. An object's row is
    ``uid - 1`` (:meth:`row_of`); returning objects are found through an index of
    end times (:meth:`find`), the objects alive at a time through one of life
    spans (:meth:`at`): both look at a few candidates however many objects there are.

    Parameters
    ----------
    max_events : int
        Events of all held samples at most (~13 bytes each). Beyond it the oldest
        objects let their events go (their row, record and thumbnail stay);
        seeking over them again, or :meth:`read_back`, brings them back.
    track_points : int
        Track rows a record keeps at most (for the overlays and for recognising
        an object seen again).
    """

    def __init__(self, max_events: int = 2_000_000, track_points: int = GUI_TRACK_POINTS):
        self.objects: list[TrackedObject] = []
        self.max_events = int(max_events)
        self.track_points = int(track_points)
        self.clear()

    def __len__(self) -> int:
        return len(self.objects)

    def clear(self) -> None:
        self.objects.clear()
        self._next = 1
        self.held_events = 0
        #: objects holding their events, least recently held first (what the budget lets go first)
        self._held: dict[int, TrackedObject] = {}
        #: ``t_end_us // SAME_END_US`` -> objects ending then (a second sighting ends in the same or a next bucket)
        self._by_end: dict[int, list[TrackedObject]] = {}
        #: ``t // SPAN_BUCKET_US`` -> objects alive at some time of that bucket
        self._by_span: dict[int, list[TrackedObject]] = {}

    def row_of(self, o: TrackedObject) -> int:
        """The table row of a stored object (objects are numbered in order and never removed, but by :meth:`clear`)."""
        return o.uid - 1

    def find(self, s: ObjectSample) -> TrackedObject | None:
        """The stored object ``s`` is a second sighting of, if any (the first listed when several qualify)."""
        k = int(s.t_end_us) // SAME_END_US
        near = [o for b in (k - 1, k, k + 1) for o in self._by_end.get(b, ())]
        for o in sorted(near, key=lambda o: o.uid):
            if _same_object(o.record, s):
                return o
        return None

    @staticmethod
    def _span_buckets(rec: ObjectRecord) -> range:
        return range(int(rec.t_start_us) // SPAN_BUCKET_US, int(rec.t_end_us) // SPAN_BUCKET_US + 1)

    def _index(self, o: TrackedObject) -> None:
        self._by_end.setdefault(int(o.record.t_end_us) // SAME_END_US, []).append(o)
        for b in self._span_buckets(o.record):
            self._by_span.setdefault(b, []).append(o)

    def _unindex(self, o: TrackedObject) -> None:
        for index, keys in ((self._by_end, (int(o.record.t_end_us) // SAME_END_US,)),
                            (self._by_span, self._span_buckets(o.record))):
            for b in keys:
                bucket = index[b]
                bucket.remove(o)
                if not bucket:
                    del index[b]

    def _hold(self, o: TrackedObject, sample: ObjectSample) -> None:
        self.held_events += sample.n_events - (len(o.held.events) if o.held is not None else 0)
        o.held = sample
        self._held.pop(o.uid, None)  # seen again: now the most recently held
        self._held[o.uid] = o

    def _let_go(self, o: TrackedObject) -> None:
        self.held_events -= len(o.held.events)
        o.held = None
        del self._held[o.uid]

    def add(self, sample: ObjectSample) -> tuple[TrackedObject, bool]:
        """Add a sample, or refresh the object it is a second sighting of; (object, whether it is new)."""
        o = self.find(sample)
        if o is not None:
            if sample.n_events >= o.n_events or o.held is None:  # a run from further back saw more of it
                self._unindex(o)
                o.record = ObjectRecord.from_sample(sample, self.track_points)
                self._index(o)
                o.n_events = sample.n_events
                o.size_px = _extent(sample)
                o.thumb_z = _packed_thumbnail(sample)
                o.contrast = compact_curve(sample.features.get("cbw")) or o.contrast
                self._hold(o, sample)
                self._keep_budget(o)
            return o, False
        o = TrackedObject(self._next, ObjectRecord.from_sample(sample, self.track_points), sample.label,
                          _extent(sample), sample.n_events, _packed_thumbnail(sample),
                          contrast=compact_curve(sample.features.get("cbw")))
        self._next += 1
        self.objects.append(o)
        self._index(o)
        self._hold(o, sample)
        self._keep_budget(o)
        return o, True

    def _keep_budget(self, keep: TrackedObject | None) -> None:
        # unlabelled objects go first, then labelled ones (their events can be read back for the export);
        # within each, the least recently held
        for labelled in (False, True):
            if self.held_events <= self.max_events:
                return
            for o in list(self._held.values()):
                if self.held_events <= self.max_events:
                    return
                if o is not keep and bool(o.label) == labelled:
                    self._let_go(o)

    def at(self, t_us: int) -> list[TrackedObject]:
        """Objects alive at ``t_us``, in order of appearance."""
        alive = [o for o in self._by_span.get(int(t_us) // SPAN_BUCKET_US, ())
                 if o.record.t_start_us <= t_us <= o.record.t_end_us]
        return sorted(alive, key=lambda o: o.uid)

    def labelled(self) -> list[TrackedObject]:
        return [o for o in self.objects if o.label]

    def read_back(self, objects, open_reader, pipeline, *, found: dict | None = None,
                  progress=None) -> list[TrackedObject]:
        """Bring back the events of ``objects`` not held, by running ``pipeline`` over their spans again.

        Parameters
        ----------
        objects : iterable of TrackedObject
        open_reader : callable
            Returns a fresh reader of the recording.
        pipeline : Pipeline
            The stages that found the objects; a clone runs (the caller's stays untouched).
        found : dict, optional
            Put the samples found here (``uid -> sample``) instead of holding them in the
            store: the store is not touched, so another thread may read back while the
            window goes on (the export worker).
        progress : callable, optional
            ``progress(fraction)`` as the spans are read; an exception it raises stops the reading.

        Returns
        -------
        list of TrackedObject
            Those whose sample was not found again (their events stay unavailable).

        Notes
        -----
        Objects close in time are read back in one pass from
        ``WARMUP_US`` before the first to ``READ_BACK_TAIL_US`` after the last; the
        samples come back one at a time and are held regardless of the budget until
        the caller let them go (:meth:`release`), so an export holds at most its own objects.
        """
        from evsort.inspection.runner import Runner

        todo = sorted((o for o in objects if o.held is None), key=lambda o: o.record.t_start_us)
        groups: list[list[TrackedObject]] = []
        group_end = 0
        for o in todo:
            if groups and o.record.t_start_us - WARMUP_US <= group_end + READ_BACK_TAIL_US:
                groups[-1].append(o)
                group_end = max(group_end, o.record.t_end_us)
            else:
                groups.append([o])
                group_end = o.record.t_end_us
        missing: list[TrackedObject] = []
        total_us = sum(max(o.record.t_end_us for o in g) - g[0].record.t_start_us + WARMUP_US + READ_BACK_TAIL_US
                       for g in groups) or 1
        done_us = 0
        for group in groups:
            a = group[0].record.t_start_us - WARMUP_US
            b = max(o.record.t_end_us for o in group) + READ_BACK_TAIL_US
            waiting = list(group)
            runner = Runner(pipeline.clone())
            for res in runner.run(_chunks_between(open_reader, a, b)):
                for s in res.samples:
                    for o in waiting:
                        if _same_object(o.record, s):
                            if found is None:
                                self._hold(o, s)
                            else:
                                found[o.uid] = s
                            waiting.remove(o)
                            break
                if progress is not None and res.raw is not None:
                    progress((done_us + min(b, res.raw.t_end) - a) / total_us)
                if not waiting:
                    break
            done_us += b - a
            missing.extend(waiting)
        return missing

    def release(self) -> None:
        """Let held events go down to the budget again (after an export read some back)."""
        self._keep_budget(None)

    def export(self, path, class_names: list[str] | None = None, *, source: str | None = None,
               read_back=None) -> int:
        """Write the labelled objects as an object data set (:class:`ObjectDatasetWriter`); return how many.

        ``read_back(objects) -> missing`` brings back the events of labelled objects the
        store let go (the objects panel passes :meth:`read_back` bound to the recording
        and the pipeline); without it such objects are refused.

        Raises
        ------
        ConfigError
            No labelled object, labelled objects whose events are gone, or several ROI sizes.
        """
        plan = self.export_plan()
        try:
            gone = [o for o, smp, _ in plan if smp is None]
            if gone and read_back is not None:
                gone = read_back(gone)
            _refuse_gone(gone)
            return write_export(path, [(o, o.held, label) for o, _, label in plan], class_names, source)
        finally:
            self.release()

    def export_plan(self) -> list[tuple[TrackedObject, ObjectSample | None, str]]:
        """What an export writes: ``(object, held sample or None, label)`` of every labelled object, taken now.

        Raises
        ------
        ConfigError
            No labelled object, or several ROI sizes.
        """
        from evsort.inspection.errors import ConfigError

        todo = self.labelled()
        if not todo:
            raise ConfigError("no labelled object to export: select objects and press 1-9 to label them")
        sizes = Counter(o.record.roi_size for o in todo)
        if len(sizes) > 1:
            raise ConfigError(
                f"labelled objects have several ROI sizes ({', '.join(map(str, sizes))}); a data set holds one"
            )
        return [(o, o.held, o.label) for o in todo]


def _refuse_gone(gone) -> None:
    from evsort.inspection.errors import ConfigError

    if gone:
        ids = [o.uid for o in gone]
        raise ConfigError(
            f"objects {', '.join(map(str, ids[:10]))}{' ...' if len(ids) > 10 else ''} were labelled after "
            "their events were let go (memory limit) and could not be read back: seek over them once "
            "more, then export"
        )


def write_export(path, items, class_names: list[str] | None, source: str | None, progress=None) -> int:
    """Write ``(object, sample, label)`` items as an object data set; ``progress(fraction)`` per object."""
    from evsort.datasets.objects_h5 import ObjectDatasetWriter

    first = items[0][0].record
    names = list(class_names or [])
    for _, _, label in items:
        if label not in names:
            names.append(label)
    generator = {"tool": "evsort gui", "source": source, "labelled_by": "user"}
    with ObjectDatasetWriter(path, first.roi_size, first.sensor_size, class_names=names, generator=generator) as w:
        for k, (_, s, label) in enumerate(items):
            w.append(dataclasses.replace(s, label=label, source=s.source or source))
            if progress is not None:
                progress((k + 1) / len(items))
    return len(items)


class _Cancelled(Exception):
    pass


class ExportThread(QThread):
    """Exports labelled objects in the background: reads back let-go events, writes the data set, reports progress.

    It works on a plan taken in the window's thread (:meth:`ObjectStore.export_plan`) and
    never changes the store: samples read back stay with the export. The file appears
    only when complete (written beside it, then renamed); a cancel leaves no file.
    """

    progress = Signal(float)
    done = Signal(object, str)  # (objects written or None, message)

    def __init__(self, store: ObjectStore, plan, path: Path, class_names, source, read_back_from=None, parent=None):
        super().__init__(parent)
        self.store, self.plan, self.path = store, plan, Path(path)
        self.class_names, self.source = class_names, source
        #: ``(open_reader, pipeline)``: where let-go events are read back from (None: they cannot be)
        self.read_back_from = read_back_from
        self._cancel = False

    def cancel(self) -> None:
        self._cancel = True

    def _report(self, fraction: float) -> None:
        if self._cancel:
            raise _Cancelled()
        self.progress.emit(float(fraction))

    def run(self) -> None:  # noqa: D401 - QThread entry point
        part = self.path.with_name(f"{self.path.stem}.exporting{self.path.suffix}")
        try:
            gone = [o for o, smp, _ in self.plan if smp is None]
            found: dict = {}
            if gone and self.read_back_from is not None:
                open_reader, pipeline = self.read_back_from
                gone = self.store.read_back(gone, open_reader, pipeline, found=found,
                                            progress=lambda f: self._report(0.9 * f))
            _refuse_gone(gone)
            items = [(o, smp if smp is not None else found[o.uid], label) for o, smp, label in self.plan]
            n = write_export(part, items, self.class_names, self.source, progress=lambda f: self._report(0.9 + 0.1 * f))
            os.replace(part, self.path)
        except _Cancelled:
            part.unlink(missing_ok=True)
            self.done.emit(None, "export cancelled")
        except EvsortError as e:
            part.unlink(missing_ok=True)
            self.done.emit(None, str(e))
        except Exception as e:  # noqa: BLE001 - a failing write must not take the window down
            part.unlink(missing_ok=True)
            self.done.emit(None, f"export failed: {type(e).__name__}: {e}")
        else:
            self.done.emit(n, f"exported {n} labelled objects to {self.path}")


def _chunks_between(open_reader, t_from: int, t_to: int):
    """The recording's chunks from ``t_from`` to ``t_to`` (events outside cut off)."""
    from evsort.inspection.events import RecordingChunk

    reader = open_reader()
    try:
        for chunk in reader.chunks():
            ev = chunk.events
            if not len(ev):
                continue
            if int(ev.t[-1]) < t_from:
                continue
            if int(ev.t[0]) > t_to:
                break
            if int(ev.t[0]) < t_from or int(ev.t[-1]) > t_to:
                chunk = RecordingChunk(ev.time_slice(t_from, t_to + 1), chunk.frames, chunk.imu, chunk.triggers,
                                       chunk.extra)
            yield chunk
    finally:
        close = getattr(reader, "close", None)
        if close is not None:
            close()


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
            if o.thumb_z is None:
                return None
            key = id(o.thumb_z)
            hit = self._thumbs.get(o.uid)
            if hit is None or hit[0] != key:
                hit = (key, _pixmap(o.thumb))
                if len(self._thumbs) >= PIXMAP_CACHE:  # the rows on screen are few: forget the oldest pixmap
                    self._thumbs.pop(next(iter(self._thumbs)))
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
        self.store = store if store is not None else ObjectStore()  # an empty store is falsy (len 0)
        self.source: str | None = None
        #: ``(open_reader, pipeline)`` of the recording the objects come from: lets the export read
        #: back the events of objects the store let go (set by the main window when it opens a file).
        self.read_back_from: tuple | None = None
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
        self.table.selectionModel().currentRowChanged.connect(lambda cur, _prev: self.show_contrast(cur.row()))
        lay.addWidget(self.table, 1)
        self.contrast_plot = ContrastPlot()
        lay.addWidget(self.contrast_plot)
        bottom = QHBoxLayout()
        self.summary = QLabel("no objects yet")
        bottom.addWidget(self.summary, 1)
        export = QPushButton("Export labelled…")
        export.clicked.connect(self._export_dialog)
        self.export_button = export
        bottom.addWidget(export)
        lay.addLayout(bottom)
        working = QHBoxLayout()
        self.export_progress = QProgressBar()
        self.export_progress.setObjectName("export_progress")
        self.export_progress.setRange(0, 1000)
        self.export_cancel = QPushButton("Cancel export")
        self.export_cancel.clicked.connect(self.cancel_export)
        working.addWidget(self.export_progress, 1)
        working.addWidget(self.export_cancel)
        lay.addLayout(working)
        self.export_progress.hide()
        self.export_cancel.hide()
        #: the export running in the background (None: none), and what the last one wrote (None: nothing)
        self.export_thread: ExportThread | None = None
        self.last_export: int | None = None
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
                self.model.row_changed(self.store.row_of(seen))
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
        self.contrast_plot.show_curve(None, None)

    def add_decisions(self, pairs) -> int:
        """Attach the classifier's decisions to their objects; return how many found their object."""
        found = 0
        for sample, d in pairs:
            o = self.store.find(sample) if sample is not None else None
            if o is None:
                continue
            o.decision = d
            found += 1
            self.model.row_changed(self.store.row_of(o))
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

    def show_contrast(self, row: int) -> None:
        """Show the CBW contrast curve of the object in ``row`` (-1: none selected)."""
        if not 0 <= row < len(self.store):
            self.contrast_plot.show_curve(None, None)
            return
        o = self.store.objects[row]
        self.contrast_plot.show_curve(o.uid, o.contrast, self.model.t_first)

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
            rb = None
            if self.read_back_from is not None:
                open_reader, pipeline = self.read_back_from

                def rb(objs):
                    return self.store.read_back(objs, open_reader, pipeline() if callable(pipeline) else pipeline)

            n = self.store.export(path, self.class_names, source=self.source, read_back=rb)
        except EvsortError as e:
            self.message.setText(str(e))
            return None
        self.message.setText(f"exported {n} labelled objects to {path}")
        return n

    def start_export(self, path) -> bool:
        """Export in the background (progress bar, cancel); False, with the reason shown, when it cannot start."""
        if self.export_thread is not None:
            self.message.setText("an export is running: wait for it or cancel it")
            return False
        try:
            plan = self.store.export_plan()
        except EvsortError as e:
            self.message.setText(str(e))
            return False
        read_back_from = None
        if self.read_back_from is not None:
            open_reader, pipeline = self.read_back_from
            # a copy taken here: the player's thread may edit the pipeline meanwhile
            read_back_from = (open_reader, (pipeline() if callable(pipeline) else pipeline).clone())
        self.export_thread = ExportThread(self.store, plan, Path(path), self.class_names, self.source,
                                          read_back_from)
        self.export_thread.progress.connect(lambda f: self.export_progress.setValue(int(1000 * f)))
        self.export_thread.done.connect(self._export_done)
        self.export_progress.setValue(0)
        self.export_progress.show()
        self.export_cancel.show()
        self.export_button.setEnabled(False)
        self.message.setText(f"exporting {len(plan)} labelled objects to {path}…")
        self.export_thread.start()
        return True

    def cancel_export(self) -> None:
        if self.export_thread is not None:
            self.export_thread.cancel()
            self.message.setText("cancelling the export…")

    def exporting(self) -> bool:
        return self.export_thread is not None

    def stop_export(self) -> None:
        """Cancel a running export and wait for its thread (the window is closing)."""
        thread = self.export_thread
        if thread is not None:
            thread.cancel()
            thread.wait(10_000)

    def _export_done(self, n, message: str) -> None:
        thread, self.export_thread = self.export_thread, None
        if thread is not None:
            thread.wait(5000)
        self.export_progress.hide()
        self.export_cancel.hide()
        self.export_button.setEnabled(True)
        self.message.setText(message)
        self.last_export = n

    def _export_dialog(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Export labelled objects", "objects.h5", "Object data sets (*.h5)")
        if path:
            self.start_export(Path(path))


def fill_store_headless(args: list[str]) -> int:
    """Run pipeline ``args[1]`` over recording ``args[0]`` into an :class:`ObjectsPanel` off screen; return 0.

    What the window does with the objects of a whole recording played through,
    without the player: for ``evsort bench memory`` (``QT_QPA_PLATFORM=offscreen``).
    ``args[2]``, when given, is the store's event budget (``max_events``).
    """
    from PySide6.QtWidgets import QApplication

    from evsort.inspection.io import open_recording
    from evsort.inspection.pipeline import Pipeline
    from evsort.inspection.runner import Runner

    path, config = args[:2]
    app = QApplication.instance() or QApplication([])
    panel = ObjectsPanel(ObjectStore(max_events=int(args[2])) if len(args) > 2 else None)
    runner = Runner(Pipeline.load(config))
    with open_recording(path) as reader:
        for res in runner.run(reader):
            if res.samples:
                panel.add_samples(res.samples)
                for row in range(len(panel.store)):  # the table paints every row's thumbnail
                    panel.model.data(panel.model.index(row, 0), Qt.DecorationRole)
    app.processEvents()
    return 0
