"""The train/evaluate dialog: a tiny model trained in the background with live curves, another cancelled."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")


def _tiny_dataset(path, per_class: int = 12, roi: int = 16):
    """Blobs and rings (two easy classes), written as an object data set."""
    from evsort.datasets.objects_h5 import ObjectDatasetWriter
    from evsort.inspection.events import Events
    from evsort.inspection.objects import ObjectSample

    rng = np.random.default_rng(0)
    classes = ("blob", "ring")
    c = (roi - 1) / 2
    with ObjectDatasetWriter(path, roi, (64, 64), class_names=classes, generator={"builder": "tests"}) as w:
        for i in range(per_class * 2):
            label = classes[i % 2]
            half = 200
            ang = rng.uniform(0, 2 * np.pi, half)
            rad = rng.uniform(0, roi * 0.18, half) if label == "blob" else rng.uniform(roi * 0.33, roi * 0.45, half)
            x = np.clip(np.round(c + rad * np.cos(ang)), 0, roi - 2).astype(np.int64)
            y = np.clip(np.round(c + rad * np.sin(ang)), 0, roi - 1).astype(np.int64)
            t = 1_000_000 * (i + 1) + np.sort(rng.integers(0, 20_000, half))
            ev = Events(np.repeat(t, 2), np.stack([x, x + 1], 1).reshape(-1), np.repeat(y, 2),
                        np.tile(np.array([1, -1], np.int8), half), roi, roi)
            first, last = int(ev.t[0]), int(ev.t[-1])
            w.append(ObjectSample(object_id=i, roi_size=roi, events=ev, t_start_us=first, t_end_us=last,
                                  track=np.zeros((1, 5)), fully_visible_us=(first, last), label=label,
                                  source="tiny", sensor_size=(64, 64)))
    return path


@pytest.fixture
def dialog(qtbot, tmp_path):
    from evsort.app.gui.train_dialog import TrainDialog

    dlg = TrainDialog(dataset=str(_tiny_dataset(tmp_path / "tiny.h5")))
    qtbot.addWidget(dlg)
    yield dlg
    dlg.close()


def _train_to_the_end(dialog, qtbot, epochs: int = 2) -> None:
    dialog.method_box.setCurrentText("cnn_recency")
    dialog.epochs.setValue(epochs)
    assert dialog.start()
    qtbot.waitUntil(lambda: not dialog.running(), timeout=300_000)
    assert dialog.state == "done", dialog.status.text()


def test_train_shows_curves_and_the_confusion_matrix_and_saves(dialog, qtbot, tmp_path):
    from evsort.inspection.models import load_model

    _train_to_the_end(dialog, qtbot)
    assert len(dialog._losses) > 0 and len(dialog._epochs) >= 1  # the curves were fed while it trained
    n = dialog.confusion.rowCount()
    assert n == 2 and dialog.confusion.columnCount() == 2
    total = sum(int(dialog.confusion.item(i, j).text()) for i in range(n) for j in range(n))
    assert total == dialog.report["test"]["samples"]
    out = tmp_path / "saved.safetensors"
    assert dialog.save_model(out) == str(out)
    assert load_model(out).classes == ["blob", "ring"]


def test_cancel_stops_training_without_a_model(dialog, qtbot):
    dialog.method_box.setCurrentText("cnn_recency")
    dialog.epochs.setValue(500)
    assert dialog.start()
    qtbot.waitUntil(lambda: len(dialog._losses) > 0 or not dialog.running(), timeout=300_000)
    dialog.cancel()
    qtbot.waitUntil(lambda: not dialog.running(), timeout=300_000)
    assert dialog.state == "cancelled" and dialog.model_file is None
    assert not dialog.save_button.isEnabled()


def test_a_missing_data_set_is_reported(qtbot):
    from evsort.app.gui.train_dialog import TrainDialog

    dlg = TrainDialog(dataset="/nonexistent.h5")
    qtbot.addWidget(dlg)
    assert not dlg.start()
    assert "no such file" in dlg.status.text()


def test_the_dialog_trains_the_model_evsort_train_makes(dialog, qtbot, tmp_path):
    """Same data set, method, epochs and seed: the dialog's model has the weights `evsort train` writes."""
    from safetensors.numpy import load_file

    from evsort.app.cli.main import main

    _train_to_the_end(dialog, qtbot)
    ours = dialog.save_model(tmp_path / "dialog.safetensors")
    cli = tmp_path / "cli.safetensors"
    assert main(["train", dialog.dataset_edit.text(),
                 "--method", "cnn_recency", "--epochs", "2", "--seed", "0", "--out", str(cli)]) == 0
    a, b = load_file(ours), load_file(str(cli))
    assert a.keys() == b.keys() and len(a) > 4
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-6, err_msg=k)
