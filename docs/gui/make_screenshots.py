"""Render every picture in docs/gui/ (run from the repository root; needs Qt, runs offscreen).

They illustrate docs/gui.md, docs/user-guide.md, docs/plugins.md and the README.
Only the bundled synthetic demo recordings (and a small simulated data set for
the training dialog) are shown: the real samples under ../shared have licences
that do not allow putting pictures of them here.

    .venv/bin/python docs/gui/make_screenshots.py            # all of them
    .venv/bin/python docs/gui/make_screenshots.py sorting training   # some (names from SHOTS)
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6.QtWidgets import QApplication  # noqa: E402

HERE = Path(__file__).resolve().parent


def main(names: list[str]) -> int:
    app = QApplication.instance() or QApplication(sys.argv[:1])
    from evsort.app.gui.main_window import MainWindow, settings_for

    unknown = sorted(set(names) - set(SHOTS))
    if unknown:
        print(f"unknown shots {', '.join(unknown)}; known: {', '.join(SHOTS)}", file=sys.stderr)
        return 2
    ini = Path(tempfile.mkdtemp(prefix="evsort-shots-")) / "s.ini"

    def window(config="freefall", model=None, size=(1500, 920)):
        w = MainWindow(settings_for(str(ini)), config=config, model=model)
        w.resize(*size)
        w.show()
        return w

    def at(w, ms, mode=None):
        if w.last_frame is None and w.wait_frame(timeout_ms=300_000) is None:  # first frame: numba's first calls
            raise RuntimeError(f"the player showed nothing: {w.last_error}")
        w.wait_scan(timeout_ms=300_000)
        if mode:
            w.mode_box.setCurrentIndex(w.mode_box.findData(mode))
        t = w._t_first() + int(ms * 1000)
        w.seek(t)
        if w.wait_frame(lambda vf: vf.t_us >= t - 1000 and (mode is None or vf.mode == mode),
                        timeout_ms=300_000) is None:
            raise RuntimeError(f"no frame at {ms} ms: {w.last_error}")
        for _ in range(200):  # after a seek the look-ahead (objects still on screen, their decisions) fills in
            if w.playback is None or not w.playback.lookahead_missing():
                break
            w.wait_frame(timeout_ms=100)
        w.wait_frame(timeout_ms=300)

    for name in names or SHOTS:
        SHOTS[name](window, at)
    del app
    return 0


def player(window, at) -> None:
    """The player on both demos: free fall, time surface with a form error, DAVIS frames, the hot-pixel
    wizard, the conveyor's statistics."""

    # 1. free fall: event frame, ROI boxes, tracks, velocity, object table with thumbnails
    w = window()
    w.open_file(_demo("freefall"))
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
    w.open_file(_demo("conveyor"))
    w.wait_frame()
    w.mode_box.setCurrentIndex(w.mode_box.findData("events"))
    w.play()
    w.wait_frame(lambda vf: vf.t_us - w._t_first() > 400_000, timeout_ms=60_000)
    w.pause()
    w.docks["statistics"].raise_()
    w.wait_frame(timeout_ms=300)
    w.grab_png(HERE / "conveyor_statistics.png")
    w.close()


def _demo(name: str) -> str:
    """A demo recording's path as the status bar should show it: from the repository root when run there."""
    from evsort.datasets import demo

    return _shown(demo.path(name))


def _demo_model(name: str) -> str:
    """The bundled model `evsort demo` uses for a scene, its path shown as :func:`_demo` shows recordings."""
    from evsort.datasets import demo

    return _shown(demo.model_path(name))


def _shown(path) -> str:
    """A bundled file's path from the repository root when run there (no local folders in the pictures)."""
    import os

    path = Path(path).resolve()
    try:
        return os.path.relpath(path)
    except ValueError:  # another drive
        return str(path)


def sorting_view(window, at) -> None:
    """The sorting view (README, user guide): class, confidence and decision on each ROI, the nozzle bar.

    The free-fall preset with the bundled HATS + SVM ball model, as `evsort demo` runs it (the model's classes
    name the objects panel's label keys).
    """
    w = window("freefall", model=_demo_model("freefall"), size=(1400, 900))
    w.open_file(_demo("freefall"))
    at(w, 205, "events")
    table = w.objects_panel.table
    table.horizontalScrollBar().setValue(table.horizontalScrollBar().maximum())  # class, confidence, decision
    w.wait_frame(timeout_ms=300)
    w.grab_png(HERE / "sorting.png")
    w.close()


def guide(window, at) -> None:
    """The user guide's pictures: the conveyor demo, the free fall as a time surface, the bundled bean model."""
    from evsort.datasets import demo

    w = window("conveyor", size=(1400, 900))
    w.open_file(_demo("conveyor"))
    at(w, 150, "events")
    w.grab_png(HERE / "guide_conveyor.png")
    w.close()
    w = window(size=(1400, 900))
    w.open_file(_demo("freefall"))
    at(w, 160, "time_surface")
    w.grab_png(HERE / "guide_time_surface.png")
    w.close()
    model = Path(demo.path("conveyor")).parent / "models" / "beans_hats_svm.safetensors"
    w = window("conveyor", model=str(model), size=(1400, 900))
    w.open_file(_demo("conveyor"))
    at(w, 300, "events")
    w.grab_png(HERE / "guide_trained_model.png")
    w.close()


def size_gate_plugin(window, at) -> None:
    """docs/plugins.md: the example plugin's stage in the pipeline dock, its labels on the ROIs.

    The example package is imported from packaging/examples and registered here, as its
    entry point would be once installed.
    """
    from evsort.inspection.registry import register

    example = HERE.parents[1] / "packaging" / "examples" / "evsort-size-gate"
    sys.path.insert(0, str(example))
    from evsort_size_gate.stage import SizeGate

    register(SizeGate)
    w = window(str(example / "size_gate.toml"), size=(1400, 900))
    w.open_file(_demo("conveyor"))
    at(w, 150, "events")
    w.grab_png(HERE / "plugin_size_gate.png")
    w.close()


def training_dialog(window, at) -> None:
    """The training dialog after training a small CNN on a small simulated ball data set (torch needed)."""
    from PySide6.QtCore import QCoreApplication, QThread

    from evsort.app.gui.train_dialog import TrainDialog
    from evsort.datasets.make import build_dataset

    data = Path(tempfile.gettempdir()) / "evsort-shots" / "balls_small.h5"  # a short path for the picture
    data.parent.mkdir(exist_ok=True)
    build_dataset("balls", data, per_class=40, seed=0)
    dlg = TrainDialog(dataset=str(data))
    dlg.resize(1000, 700)
    dlg.show()
    dlg.method_box.setCurrentText("cnn_recency")
    dlg.epochs.setValue(12)
    if not dlg.start():
        raise RuntimeError(f"training did not start: {dlg.status.text()}")
    while dlg.running():
        QCoreApplication.processEvents()
        QThread.msleep(20)
    dlg.grab().save(str(HERE / "training.png"))
    dlg.close()


def batch_dialog(window, at) -> None:
    """The batch dialog after a run over two free-fall recordings into a database, with the bundled ball model.

    The free-fall demo and a second drop simulated like it (another seed), in a temporary folder the
    picture shows no path of: the recordings, the model and the database are named from there.
    """
    from PySide6.QtCore import QCoreApplication, QThread

    from evsort.app.gui.batch_dialog import BatchDialog
    from evsort.datasets import demo
    from evsort.datasets.demo.make_demo import DEMOS
    from evsort.datasets.synthetic import simulate

    tmp = Path(tempfile.mkdtemp(prefix="evsort-shots-"))
    first = tmp / demo.path("freefall").name
    first.symlink_to(demo.path("freefall"))
    model = tmp / demo.model_path("freefall").name
    model.symlink_to(demo.model_path("freefall"))
    simulate(**{**DEMOS["freefall"], "seed": DEMOS["freefall"]["seed"] + 10}).write(tmp / "freefall_drop2.aedat4")
    cwd = Path.cwd()
    os.chdir(tmp)
    try:
        dlg = BatchDialog(preset="freefall", model=model.name)
        dlg.resize(1000, 560)
        dlg.show()
        dlg.set_inputs([first.name, "freefall_drop2.aedat4"])
        dlg.db_edit.setText("results.sqlite")
        dlg.start()
        while dlg.running():
            QCoreApplication.processEvents()
            QThread.msleep(20)
        if dlg.failed or not dlg.rows:
            raise RuntimeError(f"the batch gave no rows: {dlg.failed}")
        dlg.table.scrollToBottom()  # the end of the first recording's rows and the second's
        dlg.grab().save(str(HERE / "batch.png"))
        dlg.close()
    finally:
        os.chdir(cwd)


def objects_cbw(window, at) -> None:
    """The objects dock with the CBW contrast curve of the selected object (free fall, a cbw stage added)."""
    from evsort.inspection.pipeline import Pipeline

    pipe = Pipeline.load("freefall")
    pipe.insert(pipe.index("meanshift") + 1, "cbw")
    toml = Path(tempfile.mkdtemp(prefix="evsort-shots-")) / "freefall_cbw.toml"
    pipe.save(toml)
    w = window(str(toml))
    w.open_file(_demo("freefall"))
    at(w, 520)
    w.docks["objects"].raise_()  # tabbed with the statistics, which an earlier shot raised
    w.objects_panel.table.selectRow(1)
    w.wait_frame(timeout_ms=300)
    w.grab_png(HERE / "objects_cbw.png")
    w.close()


#: every picture's recipe, by name (each writes the files its docstring names)
SHOTS = {"player": player, "objects_cbw": objects_cbw, "sorting": sorting_view, "guide": guide,
         "size_gate": size_gate_plugin, "training": training_dialog, "batch": batch_dialog}

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
