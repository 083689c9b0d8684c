"""A trained model in the window: chosen in the file dialog or given with ``--model``, its classes name the label
keys, its predictions reach the objects panel and the ROI labels (the bundled demo model, as `evsort demo` uses)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.gui


@pytest.fixture(scope="module")
def balls_model():
    from evsort.datasets import demo
    from evsort.inspection.models import read_model_file

    path = demo.model_path("freefall")
    return str(path), list(read_model_file(path, tensors=False).metadata["classes"])


def test_a_model_from_the_file_dialog_names_the_keys_and_labels_the_objects(window, freefall_demo, balls_model,
                                                                            monkeypatch):
    import evsort.app.gui.main_window as mw
    from evsort.inspection.stages import StageKind

    model, classes = balls_model
    monkeypatch.setattr(mw.QFileDialog, "getOpenFileName", staticmethod(lambda *a, **k: (model, "")))
    assert window.objects_panel.class_names == ["good", "bad"]  # the default before a model
    window._model_dialog()
    status = window.statusBar().currentMessage()  # the model's metadata: method, representation, classes, metrics
    assert "balls_hats_svm.safetensors" in status and ", ".join(classes) in status and "hats_svm on hats" in status
    assert "test accuracy" in status
    assert window.objects_panel.class_names == classes
    steps = window.pipeline_panel.pipeline.enabled_steps()
    assert [s.kind for s in steps if s.kind in (StageKind.CLASSIFIER, StageKind.SORTER)] == [
        StageKind.CLASSIFIER, StageKind.SORTER]  # the sorter is switched on behind the classifier
    decided = play_to_the_end(window, freefall_demo[0])
    panel = window.objects_panel
    assert len(decided) >= 3
    assert {o.decision.label for o in decided} <= set(classes)
    row = panel.store.objects.index(decided[0])
    assert panel.model.data(panel.model.index(row, 8)) in classes
    # a correction with key 1 uses the model's first class
    panel.table.selectRow(row)
    panel.label_selected(1)
    assert panel.store.objects[row].label == classes[0]
    check_unsure_objects_stand_out(window, decided)


def play_to_the_end(window, path) -> list:
    """Open ``path``, play it to its end at 10x and return the objects with a decision."""
    assert window.open_file(path)
    assert window.wait_frame(timeout_ms=300_000) is not None, window.last_error  # numba's first calls
    window.speed.setValue(10.0)
    window.play()
    assert window.wait_frame(lambda vf: vf.ended, timeout_ms=300_000) is not None
    window.wait_frame(timeout_ms=300)
    return [o for o in window.objects_panel.store.objects if o.decision is not None]


def check_unsure_objects_stand_out(window, decided):
    """Unsure objects stand out (:func:`check_action_stands_out`) and show their firing time (the bundled model is
    unsure of some balls of the demo)."""
    o = check_action_stands_out(window, decided, "unsure")
    panel = window.objects_panel
    fires_ms = (o.decision.actuate_at_us - panel.model.t_first) / 1000
    assert panel.model.data(panel.model.index(panel.store.objects.index(o), 11)) == f"{fires_ms:.1f}"


def check_action_stands_out(window, decided, action: str):
    """Objects decided ``action``: its colour in the table and on the ROI box and label, and the decision filter
    shows exactly them. Returns the first such object."""
    from PySide6.QtCore import Qt
    from PySide6.QtGui import QColor

    from evsort.app.gui.objects_panel import DECISION_COLOURS

    panel = window.objects_panel
    picked = [o for o in decided if o.decision.action == action]
    assert picked, [o.decision.action for o in decided]
    o = picked[0]
    row = panel.store.objects.index(o)
    colour = QColor(*DECISION_COLOURS[action])
    assert panel.model.data(panel.model.index(row, 10)) == action
    assert panel.model.data(panel.model.index(row, 10), Qt.ForegroundRole) == colour
    panel.decision_filter.setCurrentText(action)
    assert [r for r in range(len(panel.store)) if not panel.table.isRowHidden(r)] == [
        r for r, x in enumerate(panel.store.objects) if x.decision is not None and x.decision.action == action]
    panel.decision_filter.setCurrentIndex(0)
    t = o.sample.t_end_us - 2_000
    window.seek(t)
    window.wait_frame(lambda vf: vf.t_us is not None and vf.t_us >= t - 1, timeout_ms=60_000)
    window.wait_frame(timeout_ms=300)
    view = window.view
    k = next(i for i, d in enumerate(view.drawn_objects) if d[0] == o.uid)
    assert view._rects[k].pen().color() == colour
    assert view._labels[k].toPlainText().endswith(action)
    return o


def test_gui_with_model_opens_with_it_and_the_screenshot_shows_its_decisions(qapp, tmp_path, freefall_demo,
                                                                            balls_model, monkeypatch):
    import evsort.app.cli.gui_cli as gui_cli
    from evsort.app.cli.main import main

    model, classes = balls_model
    seen = {}
    real_shot = gui_cli.screenshot

    def shot(window, out, *args, **kw):
        written = real_shot(window, out, *args, **kw)
        seen["keys"] = window.objects_panel.class_names
        seen["labels"] = [lab.toPlainText() for lab in window.view._labels if lab.isVisible()]
        seen["config"] = window.config
        return written

    monkeypatch.setattr(gui_cli, "screenshot", shot)
    path, _ = freefall_demo
    out = tmp_path / "sorting.png"
    rc = main(["gui", str(path), "--config", "freefall", "--model", model, "--screenshot", str(out), "--at-ms", "205",
               "--size", "1200x760", "--settings", str(tmp_path / "s.ini")])
    assert rc == 0 and out.stat().st_size > 0
    assert seen["config"] == "freefall" and seen["keys"] == classes
    # at 205 ms an object on screen carries the model's class, its confidence and the decision
    assert any(any(c in text for c in classes) for text in seen["labels"]), seen["labels"]


def test_late_objects_stand_out(window, freefall_demo, balls_model, monkeypatch):
    """A valve delay longer than the fall: every firing object is told too late — its own colour in the table and on
    the ROI box and label, and the decision filter finds them."""
    import evsort.app.gui.main_window as mw

    model, _ = balls_model
    monkeypatch.setattr(mw.QFileDialog, "getOpenFileName", staticmethod(lambda *a, **k: (model, "")))
    window._model_dialog()
    eject = next(s.id for s in window.pipeline_panel.pipeline.enabled_steps() if s.stage.name == "eject")
    window.pipeline_panel._set(eject, "unsure", "eject")  # every object fires: eject or unsure-eject
    window.pipeline_panel._set(eject, "valve_delay_us", 5_000_000)
    decided = play_to_the_end(window, freefall_demo[0])
    late = [o for o in decided if o.decision.action == "late"]
    # a passing object has no valve to time: only firing ones can be late
    assert late and {o.decision.action for o in decided} <= {"late", "pass"}, [o.decision.action for o in decided]
    check_action_stands_out(window, decided, "late")
