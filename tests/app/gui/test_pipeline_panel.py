"""The pipeline dock: parameter forms from the schema, live edits, structure edits, presets."""

from __future__ import annotations

import pytest
from PySide6.QtCore import Qt

pytestmark = pytest.mark.gui

BOXES = "aedat2/davis240c_IMU_translBoxes.aedat"


def _select(panel, stage_id):
    for i in range(panel.list.count()):
        if panel.list.item(i).data(Qt.UserRole) == stage_id:
            panel.list.setCurrentRow(i)
            return
    raise AssertionError(stage_id)


def test_filter_parameter_changes_the_event_count(window, real):
    assert window.open_file(real(BOXES))
    assert window.wait_frame() is not None
    t = window.wait_scan()["t_first"] + 800_000
    window.seek(t)
    before = window.wait_frame(lambda vf: vf.t_us >= t - 1000)
    assert before is not None and before.events_shown > 0
    panel = window.pipeline_panel
    _select(panel, "stc")
    form = panel.form
    assert set(form.editors) >= {"k", "dt_us"}  # generated from the schema
    form.set_text("k", "-3")  # invalid: inline error, nothing applied
    assert form.errors["k"].isVisibleTo(form) and ">=" in form.errors["k"].text()
    assert panel.pipeline.step("stc").config.k == 2
    form = panel.form
    form.set_text("k", "6")
    after = window.wait_frame(lambda vf: vf.t_us >= t - 1000 and vf.events_shown != before.events_shown)
    assert after is not None and after.events_shown < before.events_shown
    assert after.events_raw == before.events_raw
    assert panel.pipeline.step("stc").config.k == 6


def _listed(panel):
    return [panel.list.item(i).data(Qt.UserRole) for i in range(panel.list.count())]


def test_structure_edits_while_playing(window, real, qtbot):
    assert window.open_file(real(BOXES))
    window.wait_frame()
    window.play()
    panel = window.pipeline_panel
    _select(panel, "stc")
    panel.list.currentItem().setCheckState(Qt.Unchecked)  # switch stc off
    qtbot.waitUntil(lambda: not panel.pipeline.step("stc").enabled, timeout=10_000)
    off = window.wait_frame(lambda vf: vf.events_shown > 0 and vf.events_shown == vf.events_raw)
    assert off is not None  # without STC every raw event is shown
    panel.add_stage("refractory")
    qtbot.waitUntil(lambda: "refractory" in _listed(panel), timeout=10_000)
    ids = _listed(panel)
    assert ids.index("refractory") < ids.index("meanshift")  # filters go before the tracker
    _select(panel, "refractory")
    panel._move(-1)
    qtbot.waitUntil(lambda: _listed(panel).index("refractory") == ids.index("refractory") - 1, timeout=10_000)
    _select(panel, "refractory")
    panel._remove()
    qtbot.waitUntil(lambda: "refractory" not in _listed(panel), timeout=10_000)
    window.pause()
    assert "refractory" not in [s.id for s in panel.pipeline.steps]
    assert window.wait_frame(lambda vf: vf.error is None) is not None
    assert panel.add_box.findText("meanshift") >= 0 and panel.add_box.findText("cluster_tracker") >= 0


def test_save_and_reload_a_preset(window, tmp_path):
    panel = window.pipeline_panel
    _select(panel, "stc")
    panel.form.set_text("dt_us", "1234")
    assert panel.pipeline.step("stc").config.dt_us == 1234  # no recording open: applied at once
    out = tmp_path / "mine.toml"
    panel.save(out)
    assert "dt_us = 1234" in out.read_text()
    panel.load("conveyor")
    assert panel.pipeline.name == "conveyor"
    panel.load(str(out))
    assert panel.pipeline.step("stc").config.dt_us == 1234
    assert window.settings.value("last_preset") == str(out)
    panel.load(str(tmp_path / "missing.toml"))
    assert panel.error.text()  # the loader's message, the old pipeline kept
    assert panel.pipeline.step("stc").config.dt_us == 1234


def test_third_party_stage_gets_a_form(window):
    from typing import Literal

    from evsort.inspection.registry import registry
    from evsort.inspection.stages import Field, FilterStage, StageConfig

    class Cfg(StageConfig):
        gain: float = Field(1.0, gt=0, le=10, description="A gain", json_schema_extra={"unit": "x"})
        mode: Literal["a", "b"] = "a"
        on: bool = True

    class Thing(FilterStage):
        name = "gui_test_thing"
        summary = "a plugin defined by a test"
        Config = Cfg

        def process(self, packet):
            return packet

    registry.register(Thing, replace=True)
    try:
        panel = window.pipeline_panel
        panel._fill_registry()
        assert panel.add_box.findText("gui_test_thing") >= 0
        panel.add_stage("gui_test_thing")
        _select(panel, "gui_test_thing")
        form = panel.form
        assert type(form.editors["mode"]).__name__ == "QComboBox"
        assert type(form.editors["on"]).__name__ == "QCheckBox"
        assert "unit: x" in form.editors["gain"].toolTip()
        form.set_text("gain", "11")
        assert "<= 10" in form.errors["gain"].text()
        form.set_text("mode", "b")
        assert panel.pipeline.step("gui_test_thing").config.mode == "b"
    finally:
        registry.unregister("gui_test_thing")


def test_packet_cutting_is_editable_too(window, real):
    assert window.open_file(real(BOXES))
    window.wait_frame()
    form = window.pipeline_panel.settings_form
    assert set(form.editors) == {"packet_us", "packet_events"}
    form.set_text("packet_us", "0")
    assert ">= 1" in form.errors["packet_us"].text()
    window.pipeline_panel.settings_form.set_text("packet_us", "2000")
    window.wait_frame(lambda vf: window.pipeline_panel.pipeline.settings.packet_us == 2000)
    window.step()  # to the end of the packet the display stands in
    a = window.wait_frame()
    window.step()
    b = window.wait_frame(lambda vf: vf.t_us > a.t_us)
    assert b is not None and b.t_us - a.t_us == 2000  # one step is one (new, longer) packet


@pytest.mark.parametrize("name", ["full_window", "hats", "hats_svm", "truth_label", "eject"])
def test_window_representation_classifier_and_sorter_stages_get_forms_from_their_schemas(window, name):
    from evsort.inspection.registry import registry

    panel = window.pipeline_panel
    before = {s.id for s in panel.pipeline.steps}
    panel.add_stage(name)
    (sid,) = {s.id for s in panel.pipeline.steps} - before
    assert panel.pipeline.step(sid).use == name
    _select(panel, sid)
    fields = registry.get(name).Config.model_fields
    assert set(panel.form.editors) == set(fields)
    for field, info in fields.items():  # the schema's description is the editor's tooltip
        if info.description:
            assert info.description in panel.form.editors[field].toolTip()
