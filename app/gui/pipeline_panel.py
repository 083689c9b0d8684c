"""The pipeline dock: the stages in order, switches, add/remove/reorder, parameter forms, presets.

The panel never changes the pipeline itself: it hands each change as a function
to ``apply(fn, tag)`` (the player thread runs it between packets) and redraws
when :meth:`PipelinePanel.edit_finished` reports the outcome.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QComboBox,
    QFileDialog,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QScrollArea,
    QSplitter,
    QVBoxLayout,
    QWidget,
)

from evsort.inspection import presets
from evsort.inspection.errors import EvsortError
from evsort.inspection.pipeline import Pipeline, PipelineSettings
from evsort.inspection.registry import registry
from evsort.inspection.stages import validated

from .param_form import StageForm

__all__ = ["PipelinePanel", "SettingsAsStage"]


class SettingsAsStage:
    """The ``[pipeline]`` settings seen as a stage, so :class:`StageForm` draws and checks them too."""

    name = "pipeline"
    summary = "how the stream is cut into packets"

    def __init__(self, pipeline: Pipeline):
        self.pipeline = pipeline

    @property
    def config(self) -> PipelineSettings:
        return self.pipeline.settings

    def make_config(self, config, **changes) -> PipelineSettings:
        return validated(PipelineSettings, "pipeline", {**config.model_dump(), **changes})


class PipelinePanel(QWidget):
    """Edits a :class:`Pipeline` through an ``apply`` callback.

    Signals
    -------
    pipeline_replaced(Pipeline, str)
        A preset or TOML file was loaded (the new pipeline and where it came from).
    """

    pipeline_replaced = Signal(object, str)

    def __init__(self, pipeline: Pipeline, apply: Callable[[Callable, object], None], parent=None):
        super().__init__(parent)
        self.pipeline = pipeline
        self.apply = apply
        self.form: StageForm | None = None
        lay = QVBoxLayout(self)

        top = QHBoxLayout()
        self.preset_box = QComboBox()
        self.preset_box.setObjectName("preset_box")
        self.preset_box.addItems(presets.names())
        self.preset_box.setToolTip("Built-in pipeline presets")
        load_preset = QPushButton("Use preset")
        load_preset.clicked.connect(lambda: self.load(self.preset_box.currentText()))
        load_file = QPushButton("Load…")
        load_file.clicked.connect(self._load_dialog)
        save_file = QPushButton("Save…")
        save_file.clicked.connect(self._save_dialog)
        for w in (self.preset_box, load_preset, load_file, save_file):
            top.addWidget(w)
        lay.addLayout(top)

        self.title = QLabel()
        self.title.setWordWrap(True)
        lay.addWidget(self.title)
        self.settings_box = QVBoxLayout()
        lay.addLayout(self.settings_box)
        self.settings_form: StageForm | None = None
        split = QSplitter(Qt.Vertical)
        lay.addWidget(split, 1)
        upper = QWidget()
        ul = QVBoxLayout(upper)
        ul.setContentsMargins(0, 0, 0, 0)
        self.list = QListWidget()
        self.list.setObjectName("stage_list")
        self.list.currentRowChanged.connect(self._show_form)
        self.list.itemChanged.connect(self._item_toggled)
        ul.addWidget(self.list)
        row = QHBoxLayout()
        self.add_box = QComboBox()
        self.add_box.setObjectName("add_box")
        self.add_box.setToolTip("Every stage in the registry, third-party plugins included")
        self._fill_registry()
        add = QPushButton("Add")
        add.clicked.connect(self._add)
        remove = QPushButton("Remove")
        remove.clicked.connect(self._remove)
        add.setMinimumWidth(40)
        remove.setMinimumWidth(40)
        up = QPushButton("▲")
        up.setToolTip("Move the stage up")
        up.clicked.connect(lambda: self._move(-1))
        down = QPushButton("▼")
        down.setToolTip("Move the stage down")
        down.clicked.connect(lambda: self._move(+1))
        for w in (self.add_box, add, remove, up, down):
            row.addWidget(w)
        ul.addLayout(row)
        self.error = QLabel()
        self.error.setObjectName("pipeline_error")
        self.error.setStyleSheet("color: #e04040;")
        self.error.setWordWrap(True)
        ul.addWidget(self.error)
        split.addWidget(upper)
        self.form_area = QScrollArea()
        self.form_area.setWidgetResizable(True)
        split.addWidget(self.form_area)
        self.refresh()

    # views -----------------------------------------------------------------------------
    def _fill_registry(self) -> None:
        self.add_box.clear()
        for e in registry.entries():
            if e.broken:
                continue
            self.add_box.addItem(e.name)
            self.add_box.setItemData(self.add_box.count() - 1, e.origin, Qt.ToolTipRole)

    def refresh(self, select: str | None = None) -> None:
        """Redraw the list from the pipeline (after a change), keeping or moving the selection."""
        current = select or (self.selected_id() if self.list.count() else None)
        self.title.setText(f"<b>{self.pipeline.name}</b> — {self.pipeline.settings.description}")
        self._show_settings()
        i = self.preset_box.findText(self.pipeline.name)
        if i >= 0:
            self.preset_box.setCurrentIndex(i)
        self.list.blockSignals(True)
        self.list.clear()
        row = 0
        for i, s in enumerate(self.pipeline.steps):
            item = QListWidgetItem(f"{s.id}  ({s.kind.value})")
            item.setData(Qt.UserRole, s.id)
            item.setFlags(item.flags() | Qt.ItemIsUserCheckable)
            item.setCheckState(Qt.Checked if s.enabled else Qt.Unchecked)
            item.setToolTip(type(s.stage).summary)
            self.list.addItem(item)
            if s.id == current:
                row = i
        self.list.blockSignals(False)
        if self.list.count():
            self.list.setCurrentRow(row)
            self._show_form(row)
        else:
            self._show_form(-1)

    def _show_settings(self) -> None:
        if self.settings_form is not None:
            self.settings_form.setParent(None)
            self.settings_form.deleteLater()
        form = StageForm(SettingsAsStage(self.pipeline), "pipeline", only=["packet_us", "packet_events"], title=False)
        form.edit_requested.connect(
            lambda f, v: self.apply(lambda p, f=f, v=v: p.set("pipeline", f, v), ("settings", "pipeline", f))
        )
        self.settings_box.addWidget(form)
        self.settings_form = form

    def selected_id(self) -> str | None:
        item = self.list.currentItem()
        return item.data(Qt.UserRole) if item is not None else None

    def _show_form(self, row: int) -> None:
        if row < 0 or row >= len(self.pipeline.steps):
            self.form = None
            self.form_area.setWidget(QLabel("No stage selected"))
            return
        step = self.pipeline.steps[row]
        self.form = StageForm(step.stage, step.id)
        self.form.edit_requested.connect(lambda f, v, sid=step.id: self._set(sid, f, v))
        self.form_area.setWidget(self.form)

    # edits -------------------------------------------------------------------------------
    def _set(self, stage_id: str, field: str, value) -> None:
        self.apply(lambda p: p.set(stage_id, field, value), ("set", stage_id, field))

    def _item_toggled(self, item: QListWidgetItem) -> None:
        sid = item.data(Qt.UserRole)
        on = item.checkState() == Qt.Checked
        self.apply(lambda p: p.set_enabled(sid, on), ("enable", sid))

    def _add(self) -> None:
        name = self.add_box.currentText()
        if not name:
            return
        self.add_stage(name)

    def add_stage(self, name: str, params: dict | None = None, index: int | None = None) -> None:
        """Insert stage ``name`` (after the selection, or where its kind belongs)."""

        def do(p: Pipeline, name=name, params=params, index=index):
            ids = {s.id for s in p.steps}
            sid = name if name not in ids else next(f"{name}_{k}" for k in range(2, 1000) if f"{name}_{k}" not in ids)
            explicit = None if sid == name else sid
            p.insert(p.position_for(name) if index is None else index, name, params, id=explicit)

        self.apply(do, ("add", name))

    def _remove(self) -> None:
        sid = self.selected_id()
        if sid is not None:
            self.apply(lambda p: p.remove(sid), ("remove", sid))

    def _move(self, delta: int) -> None:
        sid = self.selected_id()
        if sid is None:
            return
        i = self.pipeline.index(sid) + delta
        if 0 <= i < len(self.pipeline.steps):
            self.apply(lambda p: p.move(sid, i), ("move", sid))

    def edit_finished(self, tag, error: str | None) -> None:
        """Outcome of an applied change: redraw, and show the error where it belongs."""
        if isinstance(tag, tuple) and tag and tag[0] == "set" and self.form is not None and error:
            self.form.show_error(tag[2], error)
            return
        if isinstance(tag, tuple) and tag and tag[0] == "settings" and self.settings_form is not None and error:
            self.settings_form.show_error(tag[2], error)
            return
        self.error.setText(error or "")
        sel = tag[1] if isinstance(tag, tuple) and len(tag) > 1 and tag[0] in ("move", "set") else None
        self.refresh(select=sel)

    # presets and files -------------------------------------------------------------------
    def load(self, config: str) -> None:
        """Use a preset by name or a pipeline TOML file; errors show in the panel."""
        try:
            pipe = Pipeline.load(config)
        except EvsortError as e:
            self.error.setText(str(e))
            return
        self.error.clear()
        self.pipeline = pipe
        self.refresh()
        self.pipeline_replaced.emit(pipe, str(config))

    def save(self, path: str | Path) -> None:
        try:
            self.pipeline.save(path)
        except (EvsortError, OSError) as e:
            self.error.setText(str(e))
            return
        self.error.setText("")

    def _load_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Load pipeline", "", "Pipelines (*.toml);;All files (*)")
        if path:
            self.load(path)

    def _save_dialog(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Save pipeline", f"{self.pipeline.name}.toml", "Pipelines (*.toml)")
        if path:
            self.save(path)
