"""Render the screenshots of docs/gui.md (run from the repository root; needs Qt, runs offscreen).

Only the bundled synthetic demo recordings are shown: the real samples under
../shared have licences that do not allow putting pictures of them here.

    .venv/bin/python docs/gui/make_screenshots.py
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6.QtWidgets import QApplication  # noqa: E402

HERE = Path(__file__).resolve().parent


def main() -> int:
    app = QApplication.instance() or QApplication(sys.argv[:1])
    from evsort.app.gui.main_window import MainWindow, settings_for
    from evsort.datasets import demo

    ini = Path(tempfile.mkdtemp(prefix="evsort-shots-")) / "s.ini"

    def window(config="freefall"):
        w = MainWindow(settings_for(str(ini)), config=config)
        w.resize(1500, 920)
        w.show()
        return w

    def at(w, ms, mode=None):
        if w.last_frame is None:
            w.wait_frame()
        w.wait_scan()
        if mode:
            w.mode_box.setCurrentIndex(w.mode_box.findData(mode))
        t = w._t_first() + int(ms * 1000)
        w.seek(t)
        w.wait_frame(lambda vf: vf.t_us >= t - 1000 and (mode is None or vf.mode == mode))
        w.wait_frame(timeout_ms=300)

    # 1. free fall: event frame, ROI boxes, tracks, velocity, object table with thumbnails
    w = window()
    w.open_file(demo.path("freefall"))
    at(w, 300)
    at(w, 160)
    w.objects_panel.classes_edit.setText("maple, oak, beech")
    for row, key in ((0, 1), (1, 2)):
        w.objects_panel.table.selectRow(row)
        w.objects_panel.label_selected(key)
    w.grab_png(HERE / "player_freefall.png")
    # 2. the same moment as time surface, stc selected in the pipeline panel
    for i in range(w.pipeline_panel.list.count()):
        if w.pipeline_panel.list.item(i).text().startswith("stc"):
            w.pipeline_panel.list.setCurrentRow(i)
    w.pipeline_panel.form.set_text("k", "-1")  # shows the inline validation error
    at(w, 160, "time_surface")
    w.grab_png(HERE / "time_surface_and_form_error.png")
    # 3. DAVIS frame view
    at(w, 160, "frame")
    w.grab_png(HERE / "davis_frame.png")
    # 4. hot-pixel wizard with its preview
    at(w, 5, "events")
    wiz = w.open_calibration()
    w.timeline.region.setRegion((0.0, 0.1))
    wiz.learn(wait=True)
    w.wait_frame(timeout_ms=500)
    w.grab_png(HERE / "calibration_wizard.png")
    wiz.grab().save(str(HERE / "calibration_dialog.png"))
    wiz.close()
    # 5. statistics after playing the conveyor demo
    w.pipeline_panel.load("conveyor")
    w.open_file(demo.path("conveyor"))
    w.wait_frame()
    w.mode_box.setCurrentIndex(w.mode_box.findData("events"))
    w.play()
    w.wait_frame(lambda vf: vf.t_us - w._t_first() > 400_000, timeout_ms=60_000)
    w.pause()
    w.docks["statistics"].raise_()
    w.wait_frame(timeout_ms=300)
    w.grab_png(HERE / "conveyor_statistics.png")
    w.close()
    objects_cbw(window, at)
    batch_dialog()
    del app
    return 0


def batch_dialog() -> None:
    """The batch dialog after a run over both demos into a database (stand-in classifier: the ground truth)."""
    from PySide6.QtCore import QCoreApplication, QThread

    from evsort.app.gui.batch_dialog import BatchDialog
    from evsort.datasets import demo
    from evsort.inspection.pipeline import Pipeline

    tmp = Path(tempfile.mkdtemp(prefix="evsort-shots-"))
    pipe = Pipeline.load("freefall")
    pipe.insert(pipe.index("eject"), "truth_label")
    pipe.enable("eject")
    pipe.save(tmp / "freefall_sorting.toml")
    dlg = BatchDialog(preset=str(tmp / "freefall_sorting.toml"))
    dlg.resize(1000, 560)
    dlg.show()
    dlg.set_inputs([demo.path("freefall"), demo.path("freefall")])
    dlg.db_edit.setText(str(tmp / "results.sqlite"))
    dlg.start()
    while dlg.running():
        QCoreApplication.processEvents()
        QThread.msleep(20)
    dlg.grab().save(str(HERE / "batch.png"))
    dlg.close()


def objects_cbw(window, at) -> None:
    """The objects dock with the CBW contrast curve of the selected object (free fall, a cbw stage added)."""
    from evsort.datasets import demo
    from evsort.inspection.pipeline import Pipeline

    pipe = Pipeline.load("freefall")
    pipe.insert(pipe.index("meanshift") + 1, "cbw")
    toml = Path(tempfile.mkdtemp(prefix="evsort-shots-")) / "freefall_cbw.toml"
    pipe.save(toml)
    w = window(str(toml))
    w.open_file(demo.path("freefall"))
    at(w, 520)
    w.docks["objects"].raise_()  # tabbed with the statistics, which an earlier shot raised
    w.objects_panel.table.selectRow(1)
    w.wait_frame(timeout_ms=300)
    w.grab_png(HERE / "objects_cbw.png")
    w.close()


if __name__ == "__main__":
    sys.exit(main())
