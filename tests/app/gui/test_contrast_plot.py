"""The CBW contrast curve of the selected object in the objects panel, with the chosen window marked."""

from __future__ import annotations

import numpy as np

from evsort.inspection.io import open_recording
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.runner import Runner


def test_compact_curve_keeps_the_peak_and_the_chosen_window():
    from evsort.app.gui.contrast_plot import compact_curve
    from evsort.plugins.windows import CBWResult

    starts = [np.arange(0, 50_000, 50, dtype=np.int64), np.arange(50_000, 60_000, 50, dtype=np.int64)]
    contrast = [np.ones(1000, np.int64), np.zeros(200, np.int64)]
    contrast[0][777] = 90
    res = CBWResult([(777 * 50, 777 * 50 + 2500), (50_000, 52_500)], starts, contrast,
                    [(0, 50_000), (50_000, 60_000)], 2500, 1, 50, best_contrast=[90, 0])
    c = compact_curve(res, max_points=100)
    assert len(c.starts_us) <= 100 and len(c.starts_us) == len(c.contrast)
    assert c.starts_us[np.argmax(c.contrast)] == 777 * 50 and c.contrast.max() == 90
    assert c.best == (38_850, 41_350) and c.best_contrast == 90 and c.window_us == 2500
    assert np.all(np.diff(c.starts_us) > 0)
    assert compact_curve(None) is None and compact_curve({"not": "cbw"}) is None


def test_the_selected_objects_curve_is_shown_with_its_window(qtbot, freefall_demo):
    from evsort.app.gui.objects_panel import ObjectsPanel

    pipe = Pipeline.load("freefall")
    pipe.insert(pipe.index("meanshift") + 1, "cbw")
    path, _ = freefall_demo
    panel = ObjectsPanel()
    qtbot.addWidget(panel)
    samples = []
    with open_recording(path) as reader:
        for res in Runner(pipe).run(reader):
            samples += res.samples
    assert samples
    t_first = 12_000
    panel.set_t_first(t_first)
    panel.add_samples(samples)
    o = panel.store.objects[0]
    feature = next(s for s in samples if s.object_id == samples[0].object_id).features["cbw"]
    assert o.contrast is not None and o.contrast.best == feature.best
    panel.table.selectRow(0)
    plot = panel.contrast_plot
    assert plot.shown is o.contrast
    x, y = plot.curve.getData()
    assert np.allclose(x, (o.contrast.starts_us - t_first) / 1000) and np.array_equal(y, o.contrast.contrast)
    a, b = plot.window.getRegion()
    assert np.isclose(a, (feature.best[0] - t_first) / 1000) and np.isclose(b, (feature.best[1] - t_first) / 1000)
    assert not plot.plot.isHidden() and plot.window.isVisible()
    assert f"object {o.uid}: window" in plot.caption.text()
    # the curve outlives the events: an object let go (memory budget) still shows it
    o.held = None
    panel.table.selectRow(1)
    panel.table.selectRow(0)
    assert plot.shown is o.contrast


def test_an_object_without_a_cbw_stage_says_so(qtbot, freefall_demo):
    from evsort.app.gui.objects_panel import ObjectsPanel

    path, _ = freefall_demo
    panel = ObjectsPanel()
    qtbot.addWidget(panel)
    with open_recording(path) as reader:
        for res in Runner(Pipeline.load("freefall")).run(reader):
            panel.add_samples(res.samples)
    panel.table.selectRow(0)
    assert panel.contrast_plot.shown is None and panel.contrast_plot.plot.isHidden()
    assert "no cbw window stage" in panel.contrast_plot.caption.text()
