"""Opening recordings, playing, stepping, seeking, views, bad files and settings."""

from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QMessageBox

pytestmark = pytest.mark.gui

BOXES = "aedat2/davis240c_IMU_translBoxes.aedat"


def test_open_real_file_then_play_and_step(window, qtbot, real):
    path = real(BOXES)
    assert window.open_file(path)
    first = window.wait_frame()
    assert first is not None and first.t_us is not None
    assert first.image.shape[:2] == (180, 240)
    t0 = first.t_us
    qtbot.keyClick(window, Qt.Key_Right)  # one packet forward
    stepped = window.wait_frame(lambda vf: vf.t_us > t0)
    assert stepped is not None and 0 < stepped.t_us - t0 <= 500
    window.play()
    assert window.play_button.text().endswith("Pause")
    played = window.wait_frame(lambda vf: vf.t_us > stepped.t_us + 20_000)
    assert played is not None and played.playing
    window.pause()
    assert window.play_button.text().endswith("Play")
    assert window.wait_scan()["events"] == 162771  # SOURCES.md's count: the timeline saw every event
    assert window.timeline.curve.getData()[1].max() > 0


def test_views_and_seek(window, real):
    assert window.open_file(real(BOXES))
    assert window.wait_frame() is not None
    t_first = window.wait_scan()["t_first"]
    window.seek(t_first + 1_000_000)
    vf = window.wait_frame(lambda vf: vf.t_us >= t_first + 999_000)
    assert vf is not None and vf.events_raw > 0
    for mode, ndim in (("time_surface", 3), ("recency", 2), ("events", 3)):
        window.mode_box.setCurrentIndex(window.mode_box.findData(mode))
        vf = window.wait_frame(lambda vf, m=mode: vf.mode == m)
        assert vf is not None and vf.image.ndim == ndim and vf.image.any()
    window.seek(t_first + 200_000)  # backwards
    vf = window.wait_frame(lambda vf: abs(vf.t_us - (t_first + 200_000)) <= 1000)
    assert vf is not None


def test_davis_frames_are_shown(window, freefall_demo):
    path, _ = freefall_demo
    assert window.open_file(path)
    assert window.wait_frame() is not None
    window.mode_box.setCurrentIndex(window.mode_box.findData("frame"))
    window.seek(window._t_first() + 100_000)
    vf = window.wait_frame(lambda vf: vf.mode == "frame" and vf.t_us >= window._t_first() + 99_000)
    assert vf is not None and vf.image.ndim == 2 and vf.image.max() > 0


def test_bad_file_gives_a_dialog_not_a_crash(window, tmp_path):
    bad = tmp_path / "garbage.aedat4"
    bad.write_bytes(b"#!AER-DAT4.0\r\n" + bytes(range(256)) * 4)
    assert not window.open_file(bad)
    boxes = [w for w in window.findChildren(QMessageBox) if w.isVisible()]
    assert boxes and str(bad) in boxes[-1].text()
    missing = tmp_path / "nothing.raw"
    assert not window.open_file(missing)
    assert "no such file" in window.last_error
    assert window.player is None  # nothing was opened; the window lives on


def test_settings_persist(qtbot, tmp_path, real):
    from evsort.app.gui.main_window import MainWindow, settings_for

    ini = str(tmp_path / "s.ini")
    path = str(real(BOXES))
    w1 = MainWindow(settings_for(ini), config="conveyor")
    qtbot.addWidget(w1)
    w1.show()
    assert w1.open_file(path)
    w1.pipeline_panel.load("conveyor")
    w1.accumulation.setValue(25)
    w1.mode_box.setCurrentIndex(w1.mode_box.findData("recency"))
    w1._overlay_actions["tracks"].setChecked(False)
    w1.close()
    w2 = MainWindow(settings_for(ini))
    qtbot.addWidget(w2)
    assert w2.recent_files()[0] == path
    assert w2.pipeline_panel.pipeline.name == "conveyor"  # the last preset
    assert w2.recent_menu.actions()[0].text() == path
    assert w2.accumulation.value() == 25 and w2.mode_box.currentData() == "recency"
    assert not w2.view.overlays_on["tracks"] and w2.view.overlays_on["rois"]
    w2.close()


def test_stats_show_rates_per_stage(window, freefall_demo):
    path, _ = freefall_demo
    assert window.open_file(path)
    window.wait_frame()
    window.speed.setValue(1.0)
    window.play()
    vf = window.wait_frame(lambda vf: vf.t_us - window._t_first() > 150_000, timeout_ms=30_000)
    window.pause()
    assert vf is not None
    rows = {r[0]: r for r in window.stats_panel.last}
    assert {"(source)", "hot_pixels", "stc", "meanshift"} <= set(rows)
    assert rows["(source)"][2] > 1e5  # the demo runs at about 1.4 Mev/s
    assert rows["stc"][3] < rows["stc"][2]  # the filter drops some
    assert np.isfinite(window.stats_panel.objects_per_s)


def test_a_failing_stage_is_reported_and_the_player_recovers(window, real):
    from evsort.inspection.registry import registry
    from evsort.inspection.stages import FilterStage

    class Broken(FilterStage):
        name = "gui_test_broken"
        summary = "raises on every packet"

        def process(self, packet):
            raise RuntimeError("sensor on fire")

    registry.register(Broken, replace=True)
    try:
        assert window.open_file(real(BOXES))
        window.wait_frame()
        window.pipeline_panel.add_stage("gui_test_broken", index=0)
        vf = window.wait_frame(lambda vf: vf.error is not None)
        assert vf is not None and "gui_test_broken" in vf.error and "sensor on fire" in vf.error
        boxes = [w for w in window.findChildren(QMessageBox) if w.isVisible()]
        assert boxes and "sensor on fire" in boxes[-1].text()
        window.pipeline_panel.apply(lambda p: p.set_enabled("gui_test_broken", False), ("enable", "gui_test_broken"))
        vf = window.wait_frame(lambda vf: vf.error is None and vf.events_raw > 0)
        assert vf is not None  # running again without the broken stage
    finally:
        registry.unregister("gui_test_broken")


def test_real_davis346_frames(window, real):
    assert window.open_file(real("aedat4/davis346_trimmed_eventvisionlib_sample.aedat4"))
    assert window.wait_frame() is not None
    assert window.mode_box.model().item(window.mode_box.findData("frame")).isEnabled()
    window.mode_box.setCurrentIndex(window.mode_box.findData("frame"))
    t = window.wait_scan()["t_first"] + 100_000
    window.seek(t)
    vf = window.wait_frame(lambda vf: vf.mode == "frame" and vf.t_us >= t - 1000)
    assert vf is not None and vf.image.shape == (260, 346) and vf.image.std() > 10  # a real picture, not black


def test_timeline_fills_while_a_long_file_is_read(qtbot, real):
    from evsort.app.gui.worker import ScanThread
    from evsort.inspection.io import open_recording

    path = real(BOXES)
    scan = ScanThread(lambda: open_recording(path))
    scan.PROGRESS_S = 0.0  # report after every chunk
    parts = []
    scan.progress.connect(parts.append)
    with qtbot.waitSignal(scan.scanned, timeout=30_000) as done:
        scan.start()
    scan.wait()
    qtbot.waitUntil(lambda: len(parts) >= 1, timeout=5_000)
    full = done.args[0]
    assert full["events"] == 162771 and full["counts"].sum() == 162771
    assert all(p["events"] <= full["events"] for p in parts)
    assert parts[0]["counts"].sum() == parts[0]["events"]
