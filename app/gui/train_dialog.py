"""The train/evaluate dialog: a data set and a method → ``evsort train``'s code path in the background.

:func:`evsort.datasets.classify.train` runs in a worker thread with the
dialog's :class:`~evsort.plugins.classifiers.training.TrainOptions`; its
``progress`` callback feeds live loss and validation-accuracy curves
(pyqtgraph) and is where a cancel takes effect (methods that fit in one call,
such as the HATS + SVM, report nothing until they are done). When training
ends the held-out test split is evaluated and its confusion matrix shown; the
model (written to a temporary file) is saved where the user says.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QThread, Signal
from PySide6.QtWidgets import (
    QComboBox,
    QDialog,
    QFileDialog,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QSpinBox,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
)

from evsort.inspection.errors import EvsortError

__all__ = ["TrainDialog", "TrainThread"]


class _Cancelled(Exception):
    pass


class TrainThread(QThread):
    """Trains one model; reports batches and epochs, then the report (or the error, or the cancel)."""

    batch = Signal(int, int, float)  # (epoch, batch, loss)
    epoch = Signal(int, float, object)  # (epoch, mean loss, validation accuracy or None)
    finished_ok = Signal(str, object)  # (model path, report)
    failed = Signal(str)
    cancelled = Signal()

    def __init__(self, dataset: str, method: str, epochs: int, out: Path, seed: int = 0, parent=None):
        super().__init__(parent)
        self.dataset, self.method, self.epochs, self.out, self.seed = dataset, method, epochs, out, seed
        self._cancel = False

    def cancel(self) -> None:
        self._cancel = True

    def _progress(self, epoch, epochs, b, batches, loss, val_acc) -> None:
        if self._cancel:
            raise _Cancelled()
        if val_acc is None:
            self.batch.emit(int(epoch), int(b), float(loss))
        else:
            self.epoch.emit(int(epoch), float(loss), float(val_acc))

    def run(self) -> None:  # noqa: D401 - QThread entry point
        try:
            from evsort.datasets.classify import train
            from evsort.plugins.classifiers.training import TrainOptions

            opts = TrainOptions(self.method, epochs=self.epochs, seed=self.seed, progress=self._progress,
                                command=f"evsort gui: train {self.method} on {self.dataset}")
            _clf, report = train(self.dataset, opts, out=self.out)
        except _Cancelled:
            self.cancelled.emit()
            return
        except EvsortError as e:
            self.failed.emit(str(e))
            return
        except Exception as e:  # a method's bug: say so in the dialog, keep the program
            self.failed.emit(f"{type(e).__name__}: {e}")
            return
        if self._cancel:
            self.cancelled.emit()
            return
        self.finished_ok.emit(str(self.out), report)


class TrainDialog(QDialog):
    """Pick a data set and a method, train with live curves, see the confusion matrix, save the model."""

    model_saved = Signal(str)

    def __init__(self, parent=None, dataset: str | None = None):
        super().__init__(parent)
        self.setWindowTitle("Train / evaluate a classifier")
        self.resize(900, 650)
        self.thread: TrainThread | None = None
        #: finished threads still returning from their run (kept alive until they have)
        self._ending: list[TrainThread] = []
        self.model_file: str | None = None
        self.report: dict | None = None
        self.state = "idle"  # idle | training | done | cancelled | failed
        self._tmp = Path(tempfile.mkdtemp(prefix="evsort-train-"))
        self._losses: list[float] = []
        self._epochs: list[tuple[int, float, float]] = []
        lay = QVBoxLayout(self)

        row = QHBoxLayout()
        row.addWidget(QLabel("Data set:"))
        self.dataset_edit = QLineEdit(dataset or "")
        self.dataset_edit.setPlaceholderText("object data set (.h5, from evsort dataset make)")
        row.addWidget(self.dataset_edit, 1)
        pick = QPushButton("…")
        pick.clicked.connect(self._dataset_dialog)
        row.addWidget(pick)
        row.addWidget(QLabel("Method:"))
        self.method_box = QComboBox()
        self.method_box.setObjectName("method_box")
        try:
            from evsort.plugins.classifiers.methods import METHODS

            self.method_box.addItems(list(METHODS))
        except ImportError:  # the ml extra is missing: the dialog says so when training starts
            pass
        row.addWidget(self.method_box)
        row.addWidget(QLabel("Epochs:"))
        self.epochs = QSpinBox()
        self.epochs.setRange(1, 1000)
        self.epochs.setValue(10)
        row.addWidget(self.epochs)
        lay.addLayout(row)

        row = QHBoxLayout()
        self.train_button = QPushButton("Train")
        self.train_button.clicked.connect(self.start)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.cancel_button.clicked.connect(self.cancel)
        self.save_button = QPushButton("Save model…")
        self.save_button.setEnabled(False)
        self.save_button.clicked.connect(self._save_dialog)
        for w in (self.train_button, self.cancel_button, self.save_button):
            row.addWidget(w)
        row.addStretch(1)
        lay.addLayout(row)

        curves = QHBoxLayout()
        self.loss_plot = pg.PlotWidget(title="training loss (per batch)")
        self.loss_curve = self.loss_plot.plot(pen=pg.mkPen(90, 170, 255, width=2))
        self.acc_plot = pg.PlotWidget(title="validation accuracy (per epoch)")
        self.acc_plot.setYRange(0, 1)
        self.acc_curve = self.acc_plot.plot(pen=pg.mkPen(90, 220, 110, width=2), symbol="o", symbolSize=6)
        curves.addWidget(self.loss_plot)
        curves.addWidget(self.acc_plot)
        lay.addLayout(curves, 2)

        lay.addWidget(QLabel("Confusion matrix of the held-out test split (rows: true class, columns: predicted):"))
        self.confusion = QTableWidget(0, 0)
        self.confusion.setObjectName("confusion")
        lay.addWidget(self.confusion, 1)
        self.status = QLabel("")
        self.status.setWordWrap(True)
        lay.addWidget(self.status)

    def _dataset_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Object data set", "", "Data sets (*.h5 *.hdf5);;All files (*)")
        if path:
            self.dataset_edit.setText(path)

    # training --------------------------------------------------------------------------------
    def start(self) -> bool:
        if self.thread is not None:
            return False
        dataset = self.dataset_edit.text().strip()
        if not dataset or not Path(dataset).is_file():
            self.status.setText(f"data set {dataset or '(none)'}: no such file")
            return False
        if self.method_box.count() == 0:
            self.status.setText("training needs the [ml] extra (torch, scikit-learn, safetensors)")
            return False
        method = self.method_box.currentText()
        self._losses, self._epochs = [], []
        self.loss_curve.setData([], [])
        self.acc_curve.setData([], [])
        self.confusion.setRowCount(0)
        self.confusion.setColumnCount(0)
        self.save_button.setEnabled(False)
        out = self._tmp / f"{method}.safetensors"
        self.thread = TrainThread(dataset, method, self.epochs.value(), out)
        self.thread.batch.connect(self._batch)
        self.thread.epoch.connect(self._epoch)
        self.thread.finished_ok.connect(self._done)
        self.thread.failed.connect(self._failed)
        self.thread.cancelled.connect(self._cancelled)
        self.train_button.setEnabled(False)
        self.cancel_button.setEnabled(True)
        self.state = "training"
        self.status.setText(f"training {method} on {Path(dataset).name}…")
        self.thread.start()
        return True

    def cancel(self) -> None:
        if self.thread is not None:
            self.thread.cancel()
            self.status.setText("cancelling (at the next batch)…")

    def running(self) -> bool:
        return self.thread is not None

    def _batch(self, epoch: int, b: int, loss: float) -> None:
        self._losses.append(loss)
        self.loss_curve.setData(np.arange(len(self._losses)), np.asarray(self._losses))

    def _epoch(self, epoch: int, loss: float, acc) -> None:
        self._epochs.append((epoch, loss, float(acc)))
        e = np.asarray(self._epochs)
        self.acc_curve.setData(e[:, 0], e[:, 2])
        self.status.setText(f"epoch {epoch}: loss {loss:.4f}, validation accuracy {float(acc):.3f}")

    def _finish(self, state: str) -> None:
        thread, self.thread = self.thread, None
        if thread is not None and not thread.wait(10_000):
            # still returning (a loaded machine): keep it referenced until it has, a QThread object
            # deleted while its thread runs aborts the program
            self._ending.append(thread)
            thread.finished.connect(lambda: self._ending.remove(thread))
        self.state = state
        self.train_button.setEnabled(True)
        self.cancel_button.setEnabled(False)

    def _done(self, path: str, report: dict) -> None:
        self.model_file, self.report = path, report
        self._finish("done")
        test = (report or {}).get("test") or {}
        self.show_confusion(test.get("classes") or [], test.get("confusion"))
        acc = test.get("accuracy")
        self.status.setText("trained" + (f"; test accuracy {acc:.3f}" if acc is not None else "")
                            + f" on {test.get('samples', '?')} held-out samples")
        self.save_button.setEnabled(True)

    def _failed(self, message: str) -> None:
        self._finish("failed")
        self.status.setText(message)

    def _cancelled(self) -> None:
        self._finish("cancelled")
        self.status.setText("cancelled: no model")

    def show_confusion(self, classes: list[str], confusion) -> None:
        m = np.asarray(confusion if confusion is not None else np.zeros((0, 0)), dtype=np.int64)
        n = m.shape[0] if m.ndim == 2 else 0
        names = list(classes) if len(classes) == n else [str(i) for i in range(n)]
        self.confusion.setRowCount(n)
        self.confusion.setColumnCount(n)
        self.confusion.setHorizontalHeaderLabels(names)
        self.confusion.setVerticalHeaderLabels(names)
        for i in range(n):
            for j in range(n):
                self.confusion.setItem(i, j, QTableWidgetItem(str(int(m[i, j]))))

    # saving ----------------------------------------------------------------------------------
    def save_model(self, path) -> str | None:
        if self.model_file is None:
            return None
        shutil.copyfile(self.model_file, path)
        self.status.setText(f"saved {path}")
        self.model_saved.emit(str(path))
        return str(path)

    def _save_dialog(self) -> None:
        name = Path(self.model_file).name if self.model_file else "model.safetensors"
        path, _ = QFileDialog.getSaveFileName(self, "Save model", name, "Models (*.safetensors)")
        if path:
            self.save_model(path)

    def closeEvent(self, ev) -> None:
        if self.thread is not None:
            self.thread.cancel()
            self.thread.wait(30_000)
        for thread in list(self._ending):
            thread.wait(30_000)
        super().closeEvent(ev)
