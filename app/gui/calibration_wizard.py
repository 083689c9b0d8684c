"""Hot-pixel calibration: pick a static stretch on the timeline, learn the mask, preview it, save it, use it.

Learning is :func:`evsort.plugins.filters.calibration.learn_hot_pixels` — the same
rule as ``evsort calibrate hot-pixels`` — run in a background thread.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Callable

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QDialog,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QSpinBox,
    QVBoxLayout,
)

from evsort.inspection.errors import EvsortError
from evsort.plugins.filters.calibration import HotPixelReport, learn_hot_pixels

__all__ = ["CalibrationWizard"]


class CalibrationWizard(QDialog):
    """Signals: ``preview(mask)`` after learning; ``use_mask(path)`` when the user puts the mask in the pipeline."""

    preview = Signal(object)  # HotPixelMask
    use_mask = Signal(str)
    span_picked = Signal(float, float)
    _learned = Signal(object, object)  # (report, error) from the learning thread

    def __init__(self, open_reader: Callable[[], object], duration_s: float, parent=None):
        super().__init__(parent)
        self.setWindowTitle("Hot-pixel calibration")
        self.open_reader = open_reader
        self.report: HotPixelReport | None = None
        self.saved_path: str | None = None
        self._done = threading.Event()
        lay = QVBoxLayout(self)
        lay.addWidget(QLabel("1. Pick a stretch where the scene does not move (drag the green span on the timeline).\n"
                             "2. Learn the mask and check it on the view (red pixels).\n"
                             "3. Save it and use it in the pipeline's hot_pixels stage."))
        form = QFormLayout()
        self.from_s = QDoubleSpinBox()
        self.to_s = QDoubleSpinBox()
        for w in (self.from_s, self.to_s):
            w.setDecimals(3)
            w.setRange(0.0, max(duration_s, 0.001) * 1.01 + 1e-3)
            w.setSuffix(" s")
        self.from_s.setValue(0.0)
        self.to_s.setValue(max(duration_s, 0.001))
        self.from_s.valueChanged.connect(self._span_edited)
        self.to_s.valueChanged.connect(self._span_edited)
        form.addRow("from", self.from_s)
        form.addRow("to", self.to_s)
        self.rate_hz = QLineEdit()
        self.rate_hz.setPlaceholderText("off")
        self.rate_hz.setToolTip("Absolute rate threshold in Hz (empty: off)")
        form.addRow("rate ≥ [Hz]", self.rate_hz)
        self.sigma = QDoubleSpinBox()
        self.sigma.setRange(0.0, 100.0)
        self.sigma.setValue(5.0)
        self.sigma.setToolTip("Robust outlier rule: count > median + sigma · scale (0: off)")
        form.addRow("sigma", self.sigma)
        self.min_count = QSpinBox()
        self.min_count.setRange(1, 1_000_000)
        self.min_count.setValue(5)
        form.addRow("min. events", self.min_count)
        lay.addLayout(form)
        self.result_label = QLabel("not learned yet")
        self.result_label.setObjectName("calibration_result")
        self.result_label.setWordWrap(True)
        lay.addWidget(self.result_label)
        row = QHBoxLayout()
        self.learn_button = QPushButton("Learn")
        self.learn_button.clicked.connect(lambda: self.learn())
        self.save_button = QPushButton("Save…")
        self.save_button.clicked.connect(self._save_dialog)
        self.use_button = QPushButton("Use in pipeline")
        self.use_button.clicked.connect(self.use)
        self.save_button.setEnabled(False)
        self.use_button.setEnabled(False)
        for b in (self.learn_button, self.save_button, self.use_button):
            row.addWidget(b)
        lay.addLayout(row)
        self._learned.connect(self._on_learned)

    # span ---------------------------------------------------------------------------------
    def set_span(self, a_s: float, b_s: float) -> None:
        """Set the span (seconds after the first event), e.g. from the timeline's picker."""
        for w, v in ((self.from_s, a_s), (self.to_s, b_s)):
            w.blockSignals(True)
            w.setValue(max(0.0, v))
            w.blockSignals(False)

    def _span_edited(self) -> None:
        self.span_picked.emit(self.from_s.value(), self.to_s.value())

    # learning -------------------------------------------------------------------------------
    def _params(self) -> dict:
        text = self.rate_hz.text().strip()
        rate = float(text) if text else None
        return dict(from_s=self.from_s.value(), to_s=self.to_s.value(), rate_hz=rate,
                    sigma=self.sigma.value() or None, min_count=self.min_count.value())

    def learn(self, wait: bool = False) -> None:
        """Learn in a background thread; ``wait`` blocks until done (scripts, tests)."""
        try:
            params = self._params()
        except ValueError:
            self.result_label.setText(f"rate must be a number, got {self.rate_hz.text()!r}")
            return
        self.learn_button.setEnabled(False)
        self.result_label.setText("learning…")
        self._done.clear()

        def work():
            try:
                rep = learn_hot_pixels(self.open_reader(), **params)
            except EvsortError as e:
                self._learned.emit(None, str(e))
            except Exception as e:  # a reader failing mid-file must not kill the dialog
                self._learned.emit(None, f"{type(e).__name__}: {e}")
            else:
                self._learned.emit(rep, None)
            finally:
                self._done.set()

        t = threading.Thread(target=work, name="hot-pixel learning", daemon=True)
        t.start()
        if wait:
            t.join()

    def _on_learned(self, report, error) -> None:
        self.learn_button.setEnabled(True)
        if error:
            self.report = None
            self.result_label.setText(error)
            self.save_button.setEnabled(False)
            self.use_button.setEnabled(False)
            return
        self.report = report
        m = report.mask
        top = ", ".join(f"({x}, {y}) {r:.0f} Hz" for x, y, _, r in report.top(3))
        self.result_label.setText(f"{len(m)} hot pixels ({report.describe()}); busiest: {top}")
        self.save_button.setEnabled(True)
        self.use_button.setEnabled(True)
        self.preview.emit(m)

    # saving ------------------------------------------------------------------------------------
    def save(self, path) -> str | None:
        if self.report is None:
            return None
        try:
            self.report.mask.save(path)
        except (EvsortError, OSError) as e:
            self.result_label.setText(f"cannot save: {e}")
            return None
        self.saved_path = str(Path(path).resolve())
        self.result_label.setText(self.result_label.text() + f"\nsaved to {self.saved_path}")
        return self.saved_path

    def _save_dialog(self) -> bool:
        path, _ = QFileDialog.getSaveFileName(self, "Save hot-pixel mask", "hot_pixels.json", "Masks (*.json)")
        return bool(path) and self.save(path) is not None

    def use(self) -> None:
        """Put the saved mask into the pipeline's hot_pixels stage (asks where to save it first)."""
        if self.saved_path is None and not self._save_dialog():
            return
        self.use_mask.emit(self.saved_path)
