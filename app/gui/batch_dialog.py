"""The batch dialog: recordings (files or a folder), preset and model → ``evsort classify``'s engine, in the background.

Each recording goes through :func:`evsort.inspection.batch.classify_recording`
(the task ``evsort classify`` runs per recording) in a worker thread, with a
progress bar over the files and within the current one. Cancel stops at the
next progress report; the rows so far stay in the table and can be exported
as CSV (the columns of ``evsort classify --out``).
"""

from __future__ import annotations

import csv
from pathlib import Path

from PySide6.QtCore import QThread, Signal
from PySide6.QtWidgets import (
    QComboBox,
    QDialog,
    QFileDialog,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QProgressBar,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
)

from evsort.inspection import presets
from evsort.inspection.errors import EvsortError

__all__ = ["BatchDialog", "BatchThread", "TABLE_COLUMNS"]

#: Columns the results table shows (all columns go to the CSV).
TABLE_COLUMNS = ("recording", "object_id", "label", "confidence", "decision", "eject_t_us", "nozzle")


class _Cancelled(Exception):
    pass


class BatchThread(QThread):
    """Classifies recordings one after the other; ``rows`` of each finished one are handed on."""

    progress = Signal(int, float)  # (recording index, fraction of it done)
    recording_done = Signal(int, object)  # (index, RecordingResult)
    all_done = Signal(bool)  # cancelled?

    def __init__(self, inputs: list[Path], spec: dict, base_dir: str | None = None, parent=None):
        super().__init__(parent)
        self.inputs = list(inputs)
        self.spec = spec
        self.base_dir = base_dir
        self._cancel = False

    def cancel(self) -> None:
        self._cancel = True

    def run(self) -> None:  # noqa: D401 - QThread entry point
        from evsort.inspection.batch import RecordingResult, classify_recording

        for i, path in enumerate(self.inputs):
            if self._cancel:
                break

            def report(_name, fraction, i=i):
                if self._cancel:
                    raise _Cancelled()
                self.progress.emit(i, float(fraction))

            try:
                res = classify_recording(str(path), self.spec, self.base_dir, progress=report)
            except _Cancelled:
                res = RecordingResult(str(path), error="cancelled")
            if self._cancel:
                res.error = res.error or "cancelled"
            self.recording_done.emit(i, res)
            self.progress.emit(i, 1.0)
        self.all_done.emit(self._cancel)


class BatchDialog(QDialog):
    """Pick recordings, preset and model; run; read and export the results."""

    def __init__(self, parent=None, *, preset: str = "freefall", model: str | None = None):
        super().__init__(parent)
        self.setWindowTitle("Batch classification")
        self.resize(900, 600)
        self.inputs: list[Path] = []
        self.rows: list[dict] = []
        self.failed: list[tuple[str, str]] = []
        self.thread: BatchThread | None = None
        lay = QVBoxLayout(self)

        row = QHBoxLayout()
        self.inputs_label = QLabel("no recordings chosen")
        self.inputs_label.setObjectName("batch_inputs")
        add_files = QPushButton("Files…")
        add_files.clicked.connect(self._files_dialog)
        add_folder = QPushButton("Folder…")
        add_folder.clicked.connect(self._folder_dialog)
        row.addWidget(self.inputs_label, 1)
        row.addWidget(add_files)
        row.addWidget(add_folder)
        lay.addLayout(row)

        row = QHBoxLayout()
        row.addWidget(QLabel("Preset:"))
        self.preset_box = QComboBox()
        self.preset_box.setEditable(True)  # a TOML path may be typed in
        self.preset_box.addItems(presets.names())
        self.preset_box.setCurrentText(preset)
        row.addWidget(self.preset_box, 1)
        row.addWidget(QLabel("Model:"))
        self.model_edit = QLineEdit(model or "")
        self.model_edit.setPlaceholderText("none: the preset's own classifier (if any)")
        row.addWidget(self.model_edit, 2)
        pick = QPushButton("…")
        pick.clicked.connect(self._model_dialog)
        row.addWidget(pick)
        lay.addLayout(row)

        row = QHBoxLayout()
        self.run_button = QPushButton("Run")
        self.run_button.setObjectName("batch_run")
        self.run_button.clicked.connect(self.start)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.cancel_button.clicked.connect(self.cancel)
        self.progress = QProgressBar()
        self.progress.setRange(0, 1000)
        row.addWidget(self.run_button)
        row.addWidget(self.cancel_button)
        row.addWidget(self.progress, 1)
        lay.addLayout(row)

        self.table = QTableWidget(0, len(TABLE_COLUMNS))
        self.table.setObjectName("batch_table")
        self.table.setHorizontalHeaderLabels(list(TABLE_COLUMNS))
        self.table.horizontalHeader().setStretchLastSection(True)
        lay.addWidget(self.table, 1)

        row = QHBoxLayout()
        self.status = QLabel("")
        self.status.setObjectName("batch_status")
        self.status.setWordWrap(True)
        export = QPushButton("Export CSV…")
        export.clicked.connect(self._export_dialog)
        row.addWidget(self.status, 1)
        row.addWidget(export)
        lay.addLayout(row)

    # inputs ---------------------------------------------------------------------------------
    def set_inputs(self, items) -> int:
        """Files or folders (expanded like ``evsort classify``'s arguments); returns how many recordings."""
        from evsort.inspection.batch import expand_inputs

        try:
            self.inputs = expand_inputs([str(p) for p in items])
        except EvsortError as e:
            self.status.setText(str(e))
            self.inputs = []
            return 0
        n = len(self.inputs)
        self.inputs_label.setText(f"{n} recording{'s' if n != 1 else ''}: "
                                  + ", ".join(p.name for p in self.inputs[:4]) + (" …" if n > 4 else ""))
        return n

    def _files_dialog(self) -> None:
        paths, _ = QFileDialog.getOpenFileNames(self, "Recordings")
        if paths:
            self.set_inputs(paths)

    def _folder_dialog(self) -> None:
        path = QFileDialog.getExistingDirectory(self, "Folder of recordings")
        if path:
            self.set_inputs([path])

    def _model_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Classifier model", "", "Models (*.safetensors)")
        if path:
            self.model_edit.setText(path)

    # running --------------------------------------------------------------------------------
    def start(self) -> bool:
        """Start the run in the background; False (and a message) when the settings are not usable."""
        from evsort.inspection.batch import prepare_pipeline

        if self.thread is not None:
            return False
        if not self.inputs:
            self.status.setText("choose recordings first (Files… or Folder…)")
            return False
        model = self.model_edit.text().strip() or None
        config = self.preset_box.currentText().strip()
        try:
            pipe = prepare_pipeline(config, model=model)
        except EvsortError as e:
            self.status.setText(str(e))
            return False
        base = str(Path(config).parent) if Path(config).is_file() else None
        self.rows, self.failed = [], []
        self.table.setRowCount(0)
        self.progress.setValue(0)
        self.thread = BatchThread(self.inputs, pipe.to_spec(), base)
        self.thread.progress.connect(self._progress)
        self.thread.recording_done.connect(self._recording_done)
        self.thread.all_done.connect(self._all_done)
        self.run_button.setEnabled(False)
        self.cancel_button.setEnabled(True)
        self.status.setText(f"running {len(self.inputs)} recordings…")
        self.thread.start()
        return True

    def cancel(self) -> None:
        if self.thread is not None:
            self.thread.cancel()
            self.status.setText("cancelling…")

    def _progress(self, i: int, fraction: float) -> None:
        n = max(len(self.inputs), 1)
        self.progress.setValue(int(1000 * (i + fraction) / n))

    def _recording_done(self, i: int, res) -> None:
        if res.error:
            self.failed.append((res.recording, res.error))
        for r in res.rows:
            self.rows.append(r)
            k = self.table.rowCount()
            self.table.insertRow(k)
            for c, key in enumerate(TABLE_COLUMNS):
                v = r.get(key)
                if key == "recording":
                    v = Path(str(v)).name
                elif isinstance(v, float):
                    v = f"{v:.3f}"
                self.table.setItem(k, c, QTableWidgetItem("" if v is None else str(v)))

    def _all_done(self, cancelled: bool) -> None:
        if self.thread is not None:
            self.thread.wait(5000)
        self.thread = None
        self.run_button.setEnabled(True)
        self.cancel_button.setEnabled(False)
        done = "cancelled" if cancelled else "done"
        text = f"{done}: {len(self.rows)} objects"
        if self.failed:
            text += "; failed: " + "; ".join(f"{Path(p).name}: {e}" for p, e in self.failed)
        self.status.setText(text)

    def running(self) -> bool:
        return self.thread is not None

    # export ---------------------------------------------------------------------------------
    def export_csv(self, path) -> int:
        """Write the rows (every column of ``evsort classify --out``); returns how many."""
        columns: list[str] = []
        for r in self.rows:
            columns += [k for k in r if k not in columns]
        with open(path, "w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=columns or list(TABLE_COLUMNS))
            w.writeheader()
            w.writerows(self.rows)
        return len(self.rows)

    def _export_dialog(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Export results", "results.csv", "CSV (*.csv)")
        if path:
            n = self.export_csv(path)
            self.status.setText(f"wrote {n} rows to {path}")

    def closeEvent(self, ev) -> None:
        if self.thread is not None:
            self.thread.cancel()
            self.thread.wait(10_000)
        super().closeEvent(ev)
