"""The preset a recording opens with: remembered, from its scene, by sensor size, the last one, the default."""

from __future__ import annotations

import json

from evsort.inspection.preset_choice import choose_preset, scene_of


def test_the_simulators_truth_names_the_scene(tmp_path):
    rec = tmp_path / "beans.aedat4"
    rec.write_bytes(b"")
    (tmp_path / "beans.truth.json").write_text(json.dumps({"scene": "conveyor", "objects": []}))
    assert scene_of(rec) == "conveyor"
    c = choose_preset(rec, 346, 260, last="freefall")
    assert c.preset == "conveyor" and "scene" in c.reason


def test_a_remembered_choice_wins_over_the_scene(tmp_path):
    rec = tmp_path / "beans.aedat4"
    rec.write_bytes(b"")
    (tmp_path / "beans.truth.json").write_text(json.dumps({"scene": "conveyor"}))
    c = choose_preset(rec, 346, 260, remembered={str(rec.resolve()): "freefall"})
    assert c.preset == "freefall" and c.reason == "remembered for this file"


def test_without_a_scene_the_sensor_size_then_the_last_one_decides(tmp_path):
    rec = tmp_path / "cam.raw"
    rec.write_bytes(b"")
    assert choose_preset(rec, 640, 480, by_sensor={"640x480": "conveyor"}, last="freefall").preset == "conveyor"
    assert choose_preset(rec, 346, 260, by_sensor={"640x480": "conveyor"}, last="conveyor").preset == "conveyor"
    assert choose_preset(rec, 346, 260).preset == "freefall"


def test_metadata_scene_and_broken_truth_files(tmp_path):
    rec = tmp_path / "x.h5"
    rec.write_bytes(b"")
    (tmp_path / "x.truth.json").write_text("{not json")
    assert scene_of(rec) is None
    assert scene_of(rec, {"scene": "conveyor"}) == "conveyor"
    # a scene without a preset of its name falls through to the last one used
    assert choose_preset(rec, 346, 260, {"scene": "marbles"}, last="conveyor").preset == "conveyor"
    # a remembered preset file that is gone is not used
    assert choose_preset(rec, 346, 260, remembered={str(rec.resolve()): str(tmp_path / "gone.toml")}).preset \
        == "freefall"
