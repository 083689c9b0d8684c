"""A parameter form generated from a stage's pydantic config schema, with inline validation errors.

One row per field: a check box for booleans, a combo box for choices (``Literal``
or ``Enum``), a text field for everything else (numbers, lists, paths — parsed as
``--set`` parses them). The tooltip holds the field's help, range and unit. A
value is checked against the schema as soon as it is entered; an invalid one is
shown in red under its field and never reaches the stage.
"""

from __future__ import annotations

from enum import Enum
from typing import Any

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QFormLayout,
    QLabel,
    QLineEdit,
    QVBoxLayout,
    QWidget,
)

from evsort.inspection.annotations import choices as annotation_choices
from evsort.inspection.annotations import is_bool
from evsort.inspection.errors import ConfigError
from evsort.inspection.pipeline import parse_value
from evsort.inspection.stages import Stage, describe_range

__all__ = ["StageForm", "format_value"]


def format_value(v: Any) -> str:
    """A value as the text field shows it (and :func:`parse_value` reads back)."""
    if v is None:
        return "none"
    if isinstance(v, Enum):
        v = v.value
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(format_value(x) for x in v) + "]"
    return str(v)


class StageForm(QWidget):
    """The editable parameters of one stage.

    Signals
    -------
    edit_requested(field, value)
        A valid new value was entered (not yet applied: the owner applies it between packets).
    """

    edit_requested = Signal(str, object)

    def __init__(self, stage: Stage, stage_id: str, parent=None, *, only: list[str] | None = None, title: bool = True):
        super().__init__(parent)
        self.stage = stage
        self.stage_id = stage_id
        fields = type(stage.config).model_fields
        self.fields = {k: v for k, v in fields.items() if only is None or k in only}
        self.editors: dict[str, QWidget] = {}
        self.errors: dict[str, QLabel] = {}
        outer = QVBoxLayout(self)
        outer.setContentsMargins(0, 0, 0, 0)
        if title:
            head = QLabel(f"<b>{stage_id}</b> — {type(stage).summary or type(stage).__doc__ or ''}")
            head.setWordWrap(True)
            outer.addWidget(head)
        form = QFormLayout()
        outer.addLayout(form)
        for name, finfo in self.fields.items():
            editor = self._editor(name, finfo)
            unit = (finfo.json_schema_extra or {}).get("unit") if isinstance(finfo.json_schema_extra, dict) else None
            tip = finfo.description or ""
            rng = describe_range(finfo)
            if rng:
                tip += f"\nallowed: {rng}"
            if unit:
                tip += f"\nunit: {unit}"
            editor.setToolTip(tip)
            editor.setObjectName(f"param_{name}")
            err = QLabel()
            err.setStyleSheet("color: #e04040;")
            err.setWordWrap(True)
            err.hide()
            err.setObjectName(f"error_{name}")
            box = QWidget()
            lay = QVBoxLayout(box)
            lay.setContentsMargins(0, 0, 0, 0)
            lay.setSpacing(1)
            lay.addWidget(editor)
            lay.addWidget(err)
            label = QLabel(name + (f" [{unit}]" if unit else ""))
            label.setToolTip(tip)
            form.addRow(label, box)
            self.editors[name] = editor
            self.errors[name] = err
        if title:
            outer.addStretch(1)

    def _editor(self, name: str, finfo) -> QWidget:
        value = getattr(self.stage.config, name)
        ann = finfo.annotation
        if is_bool(ann):
            w = QCheckBox()
            w.setChecked(bool(value))
            w.toggled.connect(lambda on, n=name: self._submit(n, bool(on)))
            return w
        choices = annotation_choices(ann)
        if choices:
            w = QComboBox()
            for c in choices:
                w.addItem(format_value(c), c)
            current = value.value if isinstance(value, Enum) else value
            if current in choices:
                w.setCurrentIndex(choices.index(current))
            w.currentIndexChanged.connect(lambda i, n=name, w=w: self._submit(n, w.itemData(i)))
            return w
        w = QLineEdit(format_value(value))
        w.editingFinished.connect(lambda n=name, w=w: self._submit_text(n, w.text()))
        return w

    # validation -------------------------------------------------------------------------
    def _submit_text(self, name: str, text: str) -> None:
        current = format_value(getattr(self.stage.config, name))
        if text.strip() == current and not self.errors[name].isVisible():
            return
        self._submit(name, parse_value(text, self.fields[name].annotation))

    def check(self, name: str, value: Any) -> str | None:
        """Why ``value`` is not allowed for ``name`` (None: it is)."""
        try:
            self.stage.make_config(self.stage.config, **{name: value})
        except ConfigError as e:
            msg = str(e)
            prefix = f"{type(self.stage).name}.{name}: "
            return msg[len(prefix):] if msg.startswith(prefix) else msg
        return None

    def _submit(self, name: str, value: Any) -> None:
        err = self.check(name, value)
        self.show_error(name, err)
        if err is None:
            self.edit_requested.emit(name, value)

    def show_error(self, name: str, message: str | None) -> None:
        label = self.errors.get(name)
        if label is None:
            return
        editor = self.editors[name]
        if message:
            label.setText(message)
            label.show()
            editor.setStyleSheet("border: 1px solid #e04040;")
        else:
            label.clear()
            label.hide()
            editor.setStyleSheet("")

    def set_text(self, name: str, text: str) -> None:
        """Type ``text`` into a field and submit it (as the user would; used by tests and scripts)."""
        w = self.editors[name]
        if isinstance(w, QLineEdit):
            w.setText(text)
            self._submit_text(name, text)
        elif isinstance(w, QCheckBox):
            w.setChecked(parse_value(text, bool))
        elif isinstance(w, QComboBox):
            w.setCurrentIndex(w.findText(text))
