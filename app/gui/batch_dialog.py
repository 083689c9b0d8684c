"""The batch dialog: recordings (files or a folder), preset and model → ``evsort classify``'s engine, in the background.

Each recording goes through :func:`evsort.inspection.batch.classify_recording`
(the task ``evsort classify`` runs per recording) in a worker thread, with a
progress bar over the files and within the current one. Cancel stops at the
next progress report; the rows so far stay in the table and can be exported
as CSV (the columns of ``evsort classify --out``). With a database chosen (as
``evsort classify --db``), each finished recording is written to its ``runs``,
``objects`` and ``failed`` tables, and "Open database folder" shows where the
file lies in the desktop's file manager.
"""

from __future__ import annotations

import csv
import sqlite3
import uuid
from pathlib import Path

from PySide6.QtCore import QThread, QUrl, Signal
from PySide6.QtGui import QDesktopServices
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

__all__ = ["BatchDialog", "BatchThread", "TABLE_COLUMNS", "open_folder"]

#: Columns the results table shows (all columns go to the CSV).
TABLE_COLUMNS = ("recording", "object_id", "label", "confidence", "decision", "eject_t_us", "nozzle")


class _Cancelled(Exception):
    pass


def open_folder(path: Path) -> bool:
    """Show ``path`` (a folder) in the desktop's file manager; False when the desktop could not."""
    return bool(QDesktopServices.openUrl(QUrl.fromLocalFile(str(path))))


class BatchThread(QThread):
    """Classifies recordings one after the other; ``rows`` of each finished one are handed on."""

    progress = Signal(int, float)  # (recording index, fraction of it done)
    recording_done = Signal(int, object)  # (index, RecordingResult)
    all_done = Signal(bool)  # cancelled?
    sink_error = Signal(str, str)  # (sink name, message): the database could not take a recording

    def __init__(self, inputs: list[Path], spec: dict, base_dir: str | None = None, parent=None, *,
                 db: Path | None = None, model: str = ""):
        super().__init__(parent)
        self.inputs = list(inputs)
        self.spec = spec
        self.base_dir = base_dir
        self.db = Path(db) if db is not None else None
        self.model = model
        self._cancel = False

    def cancel(self) -> None:
        self._cancel = True

    def _sinks(self):
        """The database sinks (none without a database), opened in this thread: SQLite handles stay in theirs."""
        from evsort.inspection.sinks import SinkSet, SqliteSink

        sinks = [SqliteSink(self.db)] if self.db is not None else []
        return SinkSet(sinks, on_error=self.sink_error.emit)

    def run(self) -> None:  # noqa: D401 - QThread entry point
        try:
            sinks = self._sinks()
        except (EvsortError, OSError, sqlite3.Error) as e:
            self.sink_error.emit(f"sqlite:{self.db}", str(e))
            self.all_done.emit(self._cancel)
            return
        try:
            self._run_all(sinks)
        finally:
            sinks.close()
        self.all_done.emit(self._cancel)

    def _run_all(self, sinks) -> None:
        from evsort.inspection.batch import RecordingResult, classify_recording, config_hash
        from evsort.inspection.sinks import RunInfo

        job = uuid.uuid4().hex[:12]
        spec_hash = config_hash(self.spec)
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
            run = RunInfo(f"{job}-{i:06d}", res.recording, spec_hash, self.model, res.started, res.ended, job=job)
            if res.ok:
                sinks.write(run, res.rows)
            elif res.error != "cancelled":
                sinks.write_failed(run, res.error or "")
            self.recording_done.emit(i, res)
            self.progress.emit(i, 1.0)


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
        self.model_edit = _path_field(row, "Model:", model or "", "none: the preset's own classifier (if any)",
                                      self._model_dialog, stretch=2)
        lay.addLayout(row)

        row = QHBoxLayout()
        self.db_edit = _path_field(row, "Database:", "", "none: results only in the table (as evsort classify --db "
                                   "FILE.sqlite)", self._db_dialog)
        self.db_edit.setObjectName("batch_db")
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
        #: the database the last run wrote (None: no run with a database yet)
        self.db_written: Path | None = None
        self.open_db_button = QPushButton("Open database folder")
        self.open_db_button.setObjectName("batch_open_db")
        self.open_db_button.setToolTip("show the folder of the SQLite file the last run wrote")
        self.open_db_button.setEnabled(False)
        self.open_db_button.clicked.connect(self.open_db_folder)
        row.addWidget(self.status, 1)
        row.addWidget(export)
        row.addWidget(self.open_db_button)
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

    def _db_dialog(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "SQLite database", "results.sqlite",
                                              "SQLite (*.sqlite *.db);;All files (*)",
                                              options=QFileDialog.Option.DontConfirmOverwrite)
        if path:
            self.db_edit.setText(path)

    def open_db_folder(self) -> bool:
        """Open the folder of the database the last run wrote in the file manager."""
        if self.db_written is None:
            return False
        folder = self.db_written.resolve().parent
        if not open_folder(folder):
            self.status.setText(f"could not open {folder} (no file manager?)")
            return False
        return True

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
        db_text = self.db_edit.text().strip()
        db = Path(db_text).expanduser() if db_text else None
        if db is not None and not db.parent.is_dir():
            self.status.setText(f"database {db}: folder {db.parent} does not exist")
            return False
        self.rows, self.failed = [], []
        self.table.setRowCount(0)
        self.progress.setValue(0)
        self.db_written = None
        self.open_db_button.setEnabled(False)
        self.thread = BatchThread(self.inputs, pipe.to_spec(), base, db=db, model=model or "")
        self.thread.sink_error.connect(self._sink_error)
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

    def _sink_error(self, name: str, message: str) -> None:
        self.failed.append((f"database ({name})", message))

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
        if res.rows:
            self.table.resizeColumnToContents(0)  # the recordings' names are what tells the rows apart

    def _all_done(self, cancelled: bool) -> None:
        thread = self.thread
        if thread is not None:
            thread.wait(5000)
            if thread.db is not None and thread.db.exists():
                self.db_written = thread.db
                self.open_db_button.setEnabled(True)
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


def _path_field(row, label: str, text: str, placeholder: str, pick, stretch: int = 1) -> QLineEdit:
    """A labelled path field with a "…" button that calls ``pick``, added to ``row``."""
    row.addWidget(QLabel(label))
    edit = QLineEdit(text)
    edit.setPlaceholderText(placeholder)
    row.addWidget(edit, stretch)
    button = QPushButton("…")
    button.clicked.connect(pick)
    row.addWidget(button)
    return edit
