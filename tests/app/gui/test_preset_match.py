"""Opening a recording picks its preset: its scene, else what was chosen for it, else the last one."""

from __future__ import annotations

import json

from evsort.inspection.synthetic_recording import write_synthetic


def _recording(folder, name, scene=None):
    path = write_synthetic(folder / f"{name}.h5", 20_000, width=346, height=260, rate_hz=1e6)
    if scene:
        (folder / f"{name}.truth.json").write_text(json.dumps({"scene": scene, "objects": []}))
    return path


def test_a_conveyor_recording_opens_with_the_conveyor_preset_and_a_choice_is_remembered(window, tmp_path):
    plain = _recording(tmp_path, "plain")
    beans = _recording(tmp_path, "beans", scene="conveyor")
    assert window.open_file(plain)  # the window's given config (freefall) is for the first file
    assert window.config == "freefall"
    assert window.open_file(beans)
    assert window.config == "conveyor"
    assert window.pipeline_panel.pipeline.name == window.playback.pipeline.name
    assert "scene" in window.statusBar().currentMessage()
    # the user prefers free fall for this file: it opens with that next time, although its scene says conveyor
    window.pipeline_panel.load("freefall")
    assert window.open_file(plain)
    assert window.open_file(beans)
    assert window.config == "freefall"
    assert "remembered" in window.statusBar().currentMessage()
