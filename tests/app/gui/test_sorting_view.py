"""The sorting view: a classifier stage (the truth_label stand-in) and the eject sorter in the pipeline.

Class, confidence and decision reach the objects panel and the ROI labels, the
ejection line and nozzle bar are drawn, a marker shows the nozzles while their
valve is open, and the panel filters by class and decision.
"""

from __future__ import annotations

import pytest

from evsort.inspection.pipeline import Pipeline


@pytest.fixture
def sorting_config(tmp_path):
    """The free-fall preset with the ground-truth classifier in front of its (switched on) sorter."""
    pipe = Pipeline.load("freefall")
    at = next(i for i, s in enumerate(pipe.steps) if s.use == "eject")
    pipe.insert(at, "truth_label")
    pipe.enable(next(s.id for s in pipe.steps if s.use == "eject"))
    path = tmp_path / "sorting.toml"
    pipe.save(path)
    return str(path)


@pytest.fixture
def sorting_window(qtbot, tmp_path, sorting_config):
    from evsort.app.gui.main_window import MainWindow, settings_for

    win = MainWindow(settings_for(str(tmp_path / "settings.ini")), config=sorting_config)
    qtbot.addWidget(win)
    win.resize(1200, 800)
    win.show()
    yield win
    win.close()


def test_decisions_reach_the_panel_the_overlays_and_the_filters(sorting_window, freefall_demo):
    win = sorting_window
    path, _ = freefall_demo
    assert win.open_file(path)
    vf = win.wait_frame(timeout_ms=120_000)
    assert vf is not None and vf.sorters, "the eject stage's line is in every frame"
    line = vf.sorters[0]
    assert line["p0"] == (0.0, 360.0) and len(line["nozzles"]) == 35
    assert win.view.nozzle_bar.data.shape[0] == 35
    panel = win.objects_panel
    win.speed.setValue(10.0)
    win.play()  # through the whole recording: every object is tracked, classified and sorted
    assert win.wait_frame(lambda vf: vf.ended, timeout_ms=300_000) is not None
    win.wait_frame(timeout_ms=300)
    decided = [o for o in panel.store.objects if o.decision is not None]
    assert decided, "no decision reached the objects panel"
    model = panel.model
    row = panel.store.objects.index(decided[0])
    d = decided[0].decision
    assert model.data(model.index(row, 8)) == d.label
    assert model.data(model.index(row, 9)) == f"{d.confidence:.2f}"
    assert model.data(model.index(row, 10)) == d.action
    # filters: only objects of the chosen class stay visible
    panel.class_filter.setCurrentText(d.label)
    for r, o in enumerate(panel.store.objects):
        want = o.decision is not None and o.decision.label == d.label
        assert panel.table.isRowHidden(r) is (not want)
    panel.class_filter.setCurrentIndex(0)
    assert not any(panel.table.isRowHidden(r) for r in range(len(panel.store)))
    # while a valve is open the marker sits on its nozzles
    fired = [o.decision for o in decided if o.decision.action in ("eject", "unsure") and o.decision.nozzles]
    assert fired, "the stand-in classifier is sure of every ball: the demo's target class is ejected"
    f = fired[0]
    win.seek(f.actuate_at_us + 500)
    win.wait_frame(lambda vf: vf.t_us is not None and vf.t_us >= f.actuate_at_us + 499, timeout_ms=60_000)
    win.wait_frame(timeout_ms=300)
    assert set(f.nozzles) <= set(win.view.firing_nozzles)
    # the ROI label carries class and confidence while the object is on screen
    o = decided[0]
    win.seek(o.sample.t_end_us - 2_000)
    win.wait_frame(lambda vf: vf.t_us is not None and vf.t_us >= o.sample.t_end_us - 2_001, timeout_ms=60_000)
    win.wait_frame(timeout_ms=300)
    texts = [lab.toPlainText() for lab in win.view._labels if lab.isVisible()]
    assert any(f"{d.label} {d.confidence:.2f}" in t for t in texts)
