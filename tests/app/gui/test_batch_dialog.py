"""The batch dialog: the demo recordings through classify's engine, results table, CSV, cancel."""

from __future__ import annotations

import csv

import pytest

from evsort.inspection.pipeline import Pipeline


@pytest.fixture
def sorting_config(tmp_path):
    pipe = Pipeline.load("freefall")
    at = next(i for i, s in enumerate(pipe.steps) if s.use == "eject")
    pipe.insert(at, "truth_label")  # the stand-in classifier: labels from the ground truth beside the recording
    path = tmp_path / "sorting.toml"
    pipe.save(path)
    return str(path)


def _wait(qtbot, dlg, timeout=300_000):
    qtbot.waitUntil(lambda: not dlg.running(), timeout=timeout)


def test_a_small_batch_fills_the_table_and_exports_csv(qtbot, tmp_path, sorting_config, freefall_demo):
    from evsort.app.gui.batch_dialog import TABLE_COLUMNS, BatchDialog

    dlg = BatchDialog(preset=sorting_config)
    qtbot.addWidget(dlg)
    path, truth = freefall_demo
    assert dlg.set_inputs([path, tmp_path / "missing.aedat4"]) == 2
    assert dlg.start()
    _wait(qtbot, dlg)
    assert dlg.rows, dlg.status.text()
    assert dlg.table.rowCount() == len(dlg.rows)
    labels = {dlg.table.item(r, TABLE_COLUMNS.index("label")).text() for r in range(dlg.table.rowCount())}
    assert labels <= {"rings_0", "rings_1", "rings_2", "rings_3"} and labels
    assert {r["decision"] for r in dlg.rows} <= {"eject", "pass", "unsure", "late", "off_bar", "no_crossing"}
    assert "missing.aedat4" in dlg.status.text()  # the broken input is listed, the other one completed
    out = tmp_path / "results.csv"
    assert dlg.export_csv(out) == len(dlg.rows)
    with open(out, newline="") as f:
        back = list(csv.DictReader(f))
    assert len(back) == len(dlg.rows) and back[0]["label"] == dlg.rows[0]["label"]


def test_cancel_stops_the_batch(qtbot, sorting_config, freefall_demo):
    from evsort.app.gui.batch_dialog import BatchDialog

    dlg = BatchDialog(preset=sorting_config)
    qtbot.addWidget(dlg)
    path, _ = freefall_demo
    dlg.set_inputs([path] * 6)
    assert dlg.start()
    dlg.cancel()
    _wait(qtbot, dlg)
    assert dlg.status.text().startswith("cancelled")
    assert len({r["recording"] for r in dlg.rows}) < 6 or not dlg.rows


def test_a_bad_preset_is_reported_not_run(qtbot):
    from evsort.app.gui.batch_dialog import BatchDialog

    dlg = BatchDialog(preset="no_such_preset")
    qtbot.addWidget(dlg)
    dlg.inputs = ["x.aedat4"]
    assert not dlg.start()
    assert "no_such_preset" in dlg.status.text()


def test_a_run_with_a_database_writes_it_and_opens_its_folder(qtbot, tmp_path, monkeypatch, sorting_config,
                                                              freefall_demo):
    import sqlite3

    from PySide6.QtGui import QDesktopServices

    from evsort.app.gui.batch_dialog import BatchDialog

    opened = []
    monkeypatch.setattr(QDesktopServices, "openUrl", staticmethod(lambda url: opened.append(url) or True))
    dlg = BatchDialog(preset=sorting_config)
    qtbot.addWidget(dlg)
    assert not dlg.open_db_button.isEnabled() and not dlg.open_db_folder()  # nothing written yet
    path, _ = freefall_demo
    db = tmp_path / "out" / "results.sqlite"
    db.parent.mkdir()
    dlg.set_inputs([path, tmp_path / "missing.aedat4"])
    dlg.db_edit.setText(str(db))
    assert dlg.start()
    _wait(qtbot, dlg)
    assert dlg.rows, dlg.status.text()
    with sqlite3.connect(db) as con:
        objects = con.execute("SELECT COUNT(*) FROM objects").fetchone()[0]
        runs = con.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
        failed = con.execute("SELECT recording FROM failed").fetchall()
    assert objects == len(dlg.rows) and runs == 2  # one run per recording, the failed one too
    assert [r[0] for r in failed] == [str(tmp_path / "missing.aedat4")]
    assert dlg.open_db_button.isEnabled()
    dlg.open_db_button.click()
    assert len(opened) == 1
    assert opened[0].isLocalFile() and opened[0].toLocalFile() == str(db.parent.resolve())


def test_a_database_in_a_missing_folder_is_refused(qtbot, tmp_path, sorting_config):
    from evsort.app.gui.batch_dialog import BatchDialog

    dlg = BatchDialog(preset=sorting_config)
    qtbot.addWidget(dlg)
    dlg.inputs = [tmp_path / "x.aedat4"]
    dlg.db_edit.setText(str(tmp_path / "nowhere" / "r.sqlite"))
    assert not dlg.start()
    assert "does not exist" in dlg.status.text() and not dlg.open_db_button.isEnabled()


def test_a_folder_with_the_bundled_model_gives_evsort_classifys_rows(qtbot, tmp_path, freefall_demo):
    import shutil

    from evsort.app.cli.main import main
    from evsort.app.gui.batch_dialog import BatchDialog
    from evsort.datasets import demo

    path, truth = freefall_demo
    folder = tmp_path / "recordings"
    folder.mkdir()
    shutil.copy(path, folder / path.name)
    model = str(demo.model_path("freefall"))
    dlg = BatchDialog(preset="freefall", model=model)
    qtbot.addWidget(dlg)
    assert dlg.set_inputs([folder]) == 1  # a folder is expanded like classify's arguments
    seen = []
    dlg.progress.valueChanged.connect(seen.append)
    assert dlg.start()
    _wait(qtbot, dlg)
    assert dlg.rows and dlg.progress.value() == 1000
    assert any(0 < v < 1000 for v in seen)  # the bar moved through the file
    ours = tmp_path / "dialog.csv"
    dlg.export_csv(ours)
    cli = tmp_path / "cli.csv"
    assert main(["classify", str(folder), "--config", "freefall", "--model", model, "--out", str(cli)]) == 0
    keys = ("object_id", "label", "confidence", "decision", "eject_t_us", "nozzle")

    def rows(p):
        with open(p, newline="") as f:
            return [tuple(r[k] for k in keys) for r in csv.DictReader(f)]

    assert rows(ours) == rows(cli) and len(rows(cli)) == len(dlg.rows)
