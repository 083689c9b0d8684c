"""ROI overlays on a simulated recording, labelling with keys, export as a data set, calibration wizard."""

from __future__ import annotations

import json

import pytest
from PySide6.QtCore import Qt

pytestmark = pytest.mark.gui


def _objects_at(window, t_ms):
    t = window._t_first() + int(t_ms * 1000)
    window.seek(t)
    vf = window.wait_frame(lambda vf: vf.t_us >= t - 1000 and bool(window.view.drawn_objects), timeout_ms=30_000)
    return vf


def test_roi_overlays_appear_on_a_simulated_recording(window, freefall_demo):
    path, truth = freefall_demo
    assert window.open_file(path)
    assert window.wait_frame() is not None
    window.wait_scan()
    vf = _objects_at(window, 70)  # the first ball is in full view around 40-95 ms
    assert vf is not None
    uid, x, y, full = window.view.drawn_objects[0]
    assert full  # fully visible: drawn green
    balls = json.loads(truth.read_text())["objects"]
    assert len(window.objects_panel.store) >= 1
    rect = window.view._rects[0]
    assert rect.isVisible() and rect.rect().width() == 60
    assert window.view._labels[0].textItem.toPlainText().startswith(f"#{uid}")
    assert len(balls) >= len(window.objects_panel.store)


def test_label_with_keys_and_export(window, freefall_demo, qtbot, tmp_path):
    from evsort.datasets.objects_h5 import ObjectDataset

    path, _ = freefall_demo
    assert window.open_file(path)
    window.wait_frame()
    window.wait_scan()
    assert _objects_at(window, 300) is not None  # by then the tracker handed on several balls
    panel = window.objects_panel
    n = len(panel.store)
    assert n >= 2
    panel.classes_edit.setText("maple, oak")
    panel.table.selectRow(0)
    qtbot.keyClick(window, Qt.Key_2)
    panel.table.selectRow(1)
    qtbot.keyClick(window, Qt.Key_1)
    assert [o.label for o in panel.store.objects[:2]] == ["oak", "maple"]
    assert panel.model.data(panel.model.index(0, 2)) == "oak"
    assert panel.model.data(panel.model.index(0, 0), Qt.DecorationRole) is not None  # thumbnail
    out = tmp_path / "labelled.h5"
    assert panel.export(out) == 2
    ds = ObjectDataset(out)
    assert len(ds) == 2 and ds.class_names == ["maple", "oak"]
    assert sorted(ds.class_counts().items()) == [("maple", 1), ("oak", 1)]
    s = ds[0]
    assert s.roi_size == 60 and s.n_events == panel.store.objects[0].sample.n_events
    # clicking an object jumps to it
    target = panel.store.objects[1].jump_time_us
    panel._clicked(panel.model.index(1, 1))
    assert window.wait_frame(lambda vf: abs(vf.t_us - target) <= 1000) is not None
    # seeking back and playing again does not duplicate objects, and keeps labels
    assert _objects_at(window, 300) is not None
    assert len(panel.store) == n and panel.store.objects[0].label == "oak"


def test_calibration_wizard_learns_previews_saves_and_uses(window, freefall_demo, tmp_path):
    path, truth = freefall_demo
    hot = {tuple(h[:2]) for h in json.loads(truth.read_text())["hot_pixels"]}
    assert window.open_file(path)
    window.wait_frame()
    window.wait_scan()
    wiz = window.open_calibration()
    assert window.timeline.region.isVisible()
    window.timeline.region.setRegion((0.0, 0.1))  # the span picker drives the wizard
    assert wiz.to_s.value() == pytest.approx(0.1, abs=1e-3)
    wiz.learn(wait=True)
    window.wait_frame(timeout_ms=200)
    assert wiz.report is not None
    assert {tuple(p) for p in wiz.report.mask.pixels} == hot
    assert "2 hot pixels" in wiz.result_label.text()
    assert len(window.view.hot.data) == 2  # previewed on the view
    mask = tmp_path / "mask.json"
    assert wiz.save(mask)
    wiz.use()
    vf = window.wait_frame(lambda vf: vf.hot_pixels is not None and len(vf.hot_pixels) == 2)
    assert vf is not None
    assert window.pipeline_panel.pipeline.step("hot_pixels").config.mask == str(mask.resolve())
    wiz.close()


def test_store_lets_old_unlabelled_events_go_beyond_its_budget():
    import numpy as np

    from evsort.app.gui.objects_panel import ObjectStore
    from evsort.inspection.events import Events
    from evsort.inspection.objects import ObjectSample

    def sample(i, n=1000):
        rng = np.random.default_rng(i)
        t = np.sort(rng.integers(i * 100_000, i * 100_000 + 50_000, n))
        ev = Events(t, rng.integers(0, 20, n).astype(np.uint16), rng.integers(0, 20, n).astype(np.uint16),
                    np.where(rng.random(n) < 0.5, 1, -1).astype(np.int8), 20, 20)
        track = np.array([[t[0], 50.0 + i * 30, 50, 0, 0], [t[-1], 50.0 + i * 30, 60, 0, 0]])
        return ObjectSample(i, 20, ev, int(t[0]), int(t[-1]), track, sensor_size=(346, 260))

    store = ObjectStore(max_events=2500, track_points=64)
    store.add(sample(0))
    store.objects[0].label = "keep"
    for i in (1, 2, 3):
        store.add(sample(i))
    assert store.held_events <= 2500
    dropped = [o.uid for o in store.objects if o.events_dropped]
    assert dropped == [2, 3] and not store.objects[0].events_dropped  # oldest unlabelled first; labels kept
    assert store.objects[1].n_events == 1000 and store.objects[1].thumb.any()  # row and thumbnail stay
    assert store.objects[1].sample is store.objects[1].record  # the overlays read the record
    o, new = store.add(sample(1))  # seen again (a seek): its events come back
    assert not new and not o.events_dropped and len(o.sample.events) == 1000 and o.held is o.sample
    # past the budget with only labelled objects left to drop, labelled ones go too (they can be read back)
    store.objects[1].label = "keep"
    store.objects[2].label = "keep"
    store.add(sample(4))
    assert store.held_events <= 2500 and store.objects[0].events_dropped


def test_export_reads_back_the_events_the_store_let_go(freefall_demo, tmp_path):
    from evsort.app.gui.objects_panel import ObjectStore
    from evsort.datasets.objects_h5 import ObjectDataset
    from evsort.inspection.errors import ConfigError
    from evsort.inspection.io import open_recording
    from evsort.inspection.pipeline import Pipeline
    from evsort.inspection.runner import Runner

    path, _ = freefall_demo
    pipe = Pipeline.load("freefall")
    store = ObjectStore(max_events=0)  # holds the newest object's events only: rows, records and thumbnails
    first = {}
    for res in Runner(pipe).run(open_recording(path)):
        for s in res.samples:
            o, _ = store.add(s)
            first[o.uid] = s.n_events
    newest = store.objects[-1]
    assert len(store) >= 6 and store.held_events == newest.n_events
    assert all(o.events_dropped for o in store.objects[:-1])
    store.objects[1].label = "a"
    store.objects[4].label = "b"
    with pytest.raises(ConfigError, match="could not be read back"):
        store.export(tmp_path / "no.h5")  # no recording to read back from
    out = tmp_path / "objects.h5"
    assert store.export(out, read_back=lambda objs: store.read_back(objs, lambda: open_recording(path), pipe)) == 2
    ds = ObjectDataset(out)
    assert ds.class_names == ["a", "b"] and len(ds) == 2
    for s, o in zip(ds, (store.objects[1], store.objects[4])):
        assert abs(s.n_events - first[o.uid]) <= 0.02 * first[o.uid]  # the tracker starts a warm-up before it
        assert abs(s.t_end_us - o.record.t_end_us) <= 5000
    assert store.held_events == 0  # let go again after the export, down to the budget


def _store_with_let_go_labels(path):
    from evsort.app.gui.objects_panel import ObjectStore
    from evsort.inspection.io import open_recording
    from evsort.inspection.pipeline import Pipeline
    from evsort.inspection.runner import Runner

    pipe = Pipeline.load("freefall")
    store = ObjectStore(max_events=0)  # every object but the newest lets its events go
    for res in Runner(pipe).run(open_recording(path)):
        for s in res.samples:
            store.add(s)
    store.objects[1].label = "a"
    store.objects[4].label = "b"
    return store, pipe


def test_the_export_runs_in_the_background_with_progress(qtbot, freefall_demo, tmp_path):
    from evsort.app.gui.objects_panel import ObjectsPanel
    from evsort.datasets.objects_h5 import ObjectDataset
    from evsort.inspection.io import open_recording

    path, _ = freefall_demo
    store, pipe = _store_with_let_go_labels(path)
    panel = ObjectsPanel(store)
    qtbot.addWidget(panel)
    panel.read_back_from = (lambda: open_recording(path), lambda: pipe)
    seen = []
    out = tmp_path / "objects.h5"
    assert panel.start_export(out)
    panel.export_thread.progress.connect(seen.append)
    assert panel.exporting() and not panel.export_button.isEnabled()
    assert not panel.start_export(tmp_path / "other.h5")  # one at a time
    qtbot.waitUntil(lambda: not panel.exporting(), timeout=300_000)
    assert panel.last_export == 2, panel.message.text()
    assert "exported 2 labelled objects" in panel.message.text()
    assert seen and seen[-1] == 1.0 and all(0 <= f <= 1 for f in seen)
    ds = ObjectDataset(out)
    assert ds.class_names == ["good", "bad", "a", "b"] and len(ds) == 2  # the panel's classes, then the others
    assert [s.label for s in ds] == ["a", "b"]
    assert store.held_events == store.objects[-1].n_events  # the read-back samples stayed with the export
    assert panel.export_button.isEnabled() and not list(tmp_path.glob("*.exporting*"))


def test_a_cancelled_export_leaves_no_file(qtbot, freefall_demo, tmp_path):
    from evsort.app.gui.objects_panel import ObjectsPanel
    from evsort.inspection.io import open_recording

    path, _ = freefall_demo
    store, pipe = _store_with_let_go_labels(path)
    panel = ObjectsPanel(store)
    qtbot.addWidget(panel)
    panel.read_back_from = (lambda: open_recording(path), lambda: pipe)
    out = tmp_path / "objects.h5"
    assert panel.start_export(out)
    panel.cancel_export()
    qtbot.waitUntil(lambda: not panel.exporting(), timeout=300_000)
    assert panel.message.text() == "export cancelled" and panel.last_export is None
    assert not out.exists() and not list(tmp_path.glob("*.exporting*"))
