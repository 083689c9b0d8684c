"""Pipelines: building from TOML/dicts, validation messages, --set overrides, editing, round trips, presets."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evsort.inspection import presets
from evsort.inspection.errors import ConfigError, PluginError
from evsort.inspection.pipeline import Pipeline, dump_toml, parse_override, parse_value
from evsort.inspection.registry import registry as global_registry
from evsort.inspection.stages import StageKind

FULL = """
[pipeline]
name = "toy"
description = "every kind once"
packet_us = 250

[[stage]]
use = "toy_min_x"
[stage.params]
min_x = 3

[[stage]]
use = "toy_min_x"
id = "second_cut"
enabled = false
[stage.params]
min_x = 5

[[stage]]
use = "toy_tracker"

[[stage]]
use = "toy_drop_small"

[[stage]]
use = "toy_parity"

[[stage]]
use = "toy_eject_even"

[[stage]]
use = "toy_collect"
"""


def build(text, reg, **kw):
    return Pipeline.from_toml(text, registry=reg, source="test.toml", **kw)


def test_toml_builds_stages_in_order_with_ids_and_flags(toy_registry):
    p = build(FULL, toy_registry)
    assert p.name == "toy" and p.settings.description == "every kind once"
    assert [s.id for s in p] == [
        "toy_min_x",
        "second_cut",
        "toy_tracker",
        "toy_drop_small",
        "toy_parity",
        "toy_eject_even",
        "toy_collect",
    ]
    assert [s.enabled for s in p][:2] == [True, False]
    assert p["toy_min_x"].config.min_x == 3 and p["second_cut"].config.min_x == 5
    assert p.packetization == {"span_us": 250, "count": None}
    assert [s.kind for s in p.enabled_steps()][:2] == [StageKind.FILTER, StageKind.TRACKER]


def test_toml_round_trip_gives_an_equal_pipeline(toy_registry, tmp_path):
    p = build(FULL, toy_registry)
    p.set("toy_typed", "count", 1) if "toy_typed" in [s.id for s in p] else None
    text = p.to_toml()
    assert text.startswith("[pipeline]\n") and "[[stage]]\n" in text and "[stage.params]\nmin_x = 3\n" in text
    q = Pipeline.from_toml(text, registry=toy_registry)
    assert q.to_spec() == p.to_spec()
    assert [(s.id, s.use, s.enabled, s.config) for s in q] == [(s.id, s.use, s.enabled, s.config) for s in p]
    # by file, and with only the changed parameters
    path = tmp_path / "p.toml"
    p.save(path, only_changed=True)
    saved = tomllib.loads(path.read_text())
    assert saved["stage"][0]["params"] == {"min_x": 3} and "params" not in saved["stage"][2]
    assert Pipeline.load(path, registry=toy_registry).to_spec() == p.to_spec()


def test_round_trip_of_every_field_type(toy_registry, tmp_path):
    p = Pipeline(registry=toy_registry)
    p.append(
        "toy_typed",
        {
            "count": 7,
            "ratio": 0.25,
            "flag": True,
            "label": "x y \"q\"",
            "path": str(tmp_path / "m.json"),
            "mode": "exact",
            "sizes": [4, 5, 6],
            "limit": 0,
        },
    )
    p.settings.packet_events = 1000
    p.settings.packet_us = None
    q = Pipeline.from_toml(p.to_toml(), registry=toy_registry)
    assert q["toy_typed"].config == p["toy_typed"].config
    assert q.packetization == {"span_us": None, "count": 1000}
    # None at a None default is simply left out
    p.set("toy_typed", "limit", None)
    assert "limit" not in p.to_spec()["stage"][0]["params"]


def test_relative_paths_in_a_file_are_relative_to_that_file(toy_registry, tmp_path):
    sub = tmp_path / "cfg"
    sub.mkdir()
    (sub / "p.toml").write_text(
        '[[stage]]\nuse = "toy_typed"\n[stage.params]\npath = "masks/m.json"\nmask = "m2.json"\n'
    )
    p = Pipeline.load(sub / "p.toml", registry=toy_registry)
    assert p["toy_typed"].config.path == sub / "masks" / "m.json"
    assert p["toy_typed"].config.mask == str(sub / "m2.json")  # a text field marked as a path
    p.save(sub / "again.toml")  # written back relative to the file's folder
    params = tomllib.loads((sub / "again.toml").read_text())["stage"][0]["params"]
    assert params["path"] == "masks/m.json" and params["mask"] == "m2.json"
    # on the command line a relative path stays relative to the working folder
    p.override("toy_typed.mask=here.json")
    assert p["toy_typed"].config.mask == "here.json"


@pytest.mark.parametrize(
    "text, message",
    [
        (
            '[[stage]]\nuse = "toy_min"\n',
            r"test.toml: stage #1 \('toy_min'\): unknown stage 'toy_min'; did you mean 'toy_min_x'",
        ),
        (
            '[[stage]]\nuse = "toy_min_x"\n[stage.params]\nminx = 1\n',
            r"stage #1 \('toy_min_x'\): toy_min_x.minx: unknown parameter; did you mean 'min_x'\? \(known: min_x\)",
        ),
        (
            '[[stage]]\nuse = "toy_min_x"\n[stage.params]\nmin_x = 99999\n',
            r"toy_min_x.min_x: Input should be less than or equal to 4096, got 99999 \(allowed: >= 0, <= 4096\)",
        ),
        (
            '[[stage]]\nuse = "toy_typed"\n[stage.params]\nmode = "slow"\n',
            r"toy_typed.mode: .*got 'slow' \(allowed: one of 'fast', 'exact'\)",
        ),
        ('[[stage]]\nuse = "toy_min_x"\nmin_x = 3\n', r"unknown key 'min_x' — parameters go under \[stage.params\]"),
        ('[[stage]]\nuse = "toy_min_x"\nenabled = "yes"\n', r"enabled must be true or false"),
        ('[[stage]]\nenabled = true\n', r"stage #1: needs `use = \"STAGE_NAME\"`"),
        ('[[stages]]\nuse = "toy_min_x"\n', r"unknown top-level key 'stages'; did you mean 'stage'"),
        ('[stage]\nuse = "toy_min_x"\n', r"stages are written as \[\[stage\]\] tables"),
        (
            '[pipeline]\npacket_us = 0\n',
            r"pipeline.packet_us: .*greater than or equal to 1, got 0 \(allowed: >= 1, <= 10000000\)",
        ),
        ('[pipeline]\npacket_us = 10\npacket_events = 10\n', r"both packet_us and packet_events"),
        ('[pipeline]\npaket_us = 10\n', r"pipeline.paket_us: unknown parameter; did you mean 'packet_us'"),
        (
            '[[stage]]\nuse = "toy_min_x"\n[[stage]]\nuse = "toy_min_x"\n',
            r"stage #2 \('toy_min_x'\): the id 'toy_min_x' is already used by stage #1",
        ),
        ('[[stage]]\nuse = "toy_min_x"\nid = "a.b"\n', r"stage id 'a.b' must start with a letter"),
        (
            '[[stage]]\nuse = "toy_tracker"\n[[stage]]\nuse = "toy_min_x"\n',
            r"stage #2 \('toy_min_x', a filter\) cannot come after stage #1 \('toy_tracker', a tracker\)",
        ),
        ('[[stage]]\nuse = "toy_tracker"\n[[stage]]\nuse = "toy_tracker"\nid = "t2"\n', r"at most one tracker"),
        ('this is not toml', r"test.toml: not valid TOML"),
    ],
)
def test_bad_pipelines_say_what_is_wrong(toy_registry, text, message):
    with pytest.raises(ConfigError, match=message):
        build(text, toy_registry)


def test_missing_required_parameter_is_named(toy_registry, toys):
    from evsort.inspection.stages import Field, FilterStage, StageConfig

    class NeedsMask(FilterStage):
        name = "toy_needs_mask"

        class Config(StageConfig):
            mask: str = Field(..., description="Mask file.")

        def process(self, packet):
            return packet

    toy_registry.register(NeedsMask)
    with pytest.raises(ConfigError, match=r"toy_needs_mask.mask: Field required$"):
        build('[[stage]]\nuse = "toy_needs_mask"\n', toy_registry)


def test_a_stage_that_fails_to_start_is_named(toy_registry):
    from evsort.inspection.stages import FilterStage

    class Crashy(FilterStage):
        name = "toy_crashy"

        def __init__(self, config=None, **kw):
            super().__init__(config, **kw)
            raise OSError("no device")

    toy_registry.register(Crashy)
    with pytest.raises(
        PluginError, match=r"stage #1 \('toy_crashy'\): stage 'toy_crashy' .* failed to start: OSError: no device"
    ):
        build('[[stage]]\nuse = "toy_crashy"\n', toy_registry)


# --set ----------------------------------------------------------------------------


def test_overrides_parse_by_field_type(toy_registry):
    p = Pipeline(registry=toy_registry)
    p.append("toy_typed")
    for text in ["toy_typed.count=7", "toy_typed.ratio=0.125", "toy_typed.flag=true", "toy_typed.label=2000",
                 "toy_typed.path=masks/m.json", "toy_typed.mode=exact", "toy_typed.sizes=3,4", "toy_typed.limit=12"]:
        p.override(text)
    c = p["toy_typed"].config
    assert (c.count, c.ratio, c.flag, c.label, c.path, c.mode, c.sizes, c.limit) == (
        7, 0.125, True, "2000", Path("masks/m.json"), "exact", [3, 4], 12)
    p.apply_overrides(["toy_typed.sizes=[9]", "toy_typed.limit=none", "toy_typed.flag=no", 'toy_typed.label="quoted"'])
    c = p["toy_typed"].config
    assert (c.sizes, c.limit, c.flag, c.label) == ([9], None, False, "quoted")


def test_parse_value_by_annotation():
    assert parse_value("2000", int) == 2000
    assert parse_value(" 2e3 ", float) == 2000.0
    assert parse_value("true", bool) is True
    assert parse_value("true", str) == "true"
    assert parse_value("", int | None) is None
    assert parse_value("1, 2", list[int]) == [1, 2]
    assert parse_value("abc", int) == "abc"  # left for the schema to reject with its range


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "toy_min_x.min_x=-1",
            r"toy_min_x.min_x: Input should be greater than or equal to 0, got -1 \(allowed: >= 0, <= 4096\)",
        ),
        ("toy_min_x.min_x=abc", r"toy_min_x.min_x: Input should be a valid integer.*got 'abc'"),
        ("toy_min_x.minx=1", r"toy_min_x.minx: unknown parameter of stage 'toy_min_x'; did you mean 'min_x'"),
        ("toy_mn_x.min_x=1", r"no stage 'toy_mn_x' in pipeline 'toy'; did you mean 'toy_min_x'"),
        ("second_cut.min_x=5000", r"second_cut.min_x: Input should be less than or equal to 4096"),
        ("toy_min_x.enabled=maybe", r"toy_min_x.enabled: must be true or false"),
        ("pipeline.packet_us=-5", r"pipeline.packet_us: .*greater than or equal to 1"),
        ("pipeline.pakcet_us=5", r"pipeline.pakcet_us: unknown setting; did you mean 'packet_us'"),
        ("toy_min_x=3", r"expected STAGE.FIELD=VALUE"),
        ("toy_min_x.min_x", r"expected STAGE.FIELD=VALUE"),
    ],
)
def test_bad_overrides_say_what_is_wrong(toy_registry, text, message):
    p = build(FULL, toy_registry)
    before = p.to_spec()
    with pytest.raises(ConfigError, match=message):
        p.override(text)
    assert p.to_spec() == before  # nothing changed


def test_overrides_address_stages_by_id_and_reach_the_pipeline_table(toy_registry):
    p = build(FULL, toy_registry)
    p.apply_overrides(
        ["second_cut.min_x=7", "second_cut.enabled=true", "toy_collect.enabled=false", "pipeline.packet_events=64"]
    )
    assert p["second_cut"].config.min_x == 7 and p["second_cut"].enabled and not p["toy_collect"].enabled
    assert p.packetization == {"span_us": None, "count": 64}
    p.override("pipeline.packet_us=1000")
    assert p.packetization == {"span_us": 1000, "count": None}


def test_a_use_name_appearing_twice_needs_the_id(toy_registry):
    p = Pipeline(registry=toy_registry)
    p.append("toy_min_x", id="a")
    p.append("toy_min_x", id="b")
    with pytest.raises(ConfigError, match=r"stage 'toy_min_x' appears 2 times; address one by its id \(a, b\)"):
        p.override("toy_min_x.min_x=1")


def test_parse_override():
    assert parse_override("stc.dt_us=2000") == ("stc", "dt_us", "2000")
    assert parse_override(" hot_pixels.mask = a=b.json") == ("hot_pixels", "mask", " a=b.json")


def test_set_runs_the_stages_config_hook(toy_registry, toys):
    calls = []

    class Hooked(toys.MinX):
        name = "toy_hooked"

        def on_config_changed(self):
            calls.append(self.config.min_x)

    toy_registry.register(Hooked)
    p = Pipeline(registry=toy_registry)
    p.append("toy_hooked")
    p.set("toy_hooked", "min_x", 4)
    assert calls == [4]


# editing (the GUI) -----------------------------------------------------------------


def test_insert_remove_move_enable(toy_registry, toys):
    p = Pipeline(registry=toy_registry)
    p.append("toy_tracker")
    p.insert(0, "toy_min_x", {"min_x": 2})
    p.insert(1, toys.PassThrough(), id="noop")
    p.append("toy_collect")
    assert [s.id for s in p] == ["toy_min_x", "noop", "toy_tracker", "toy_collect"]
    p.move("toy_collect", 0)  # sinks stand anywhere
    assert [s.id for s in p] == ["toy_collect", "toy_min_x", "noop", "toy_tracker"]
    with pytest.raises(ConfigError, match="cannot come after"):
        p.move("toy_tracker", 0)
    assert [s.id for s in p] == ["toy_collect", "toy_min_x", "noop", "toy_tracker"]  # unchanged
    with pytest.raises(ConfigError, match="cannot move"):
        p.move("noop", 9)
    p.disable("noop")
    assert [s.id for s in p.enabled_steps()] == ["toy_collect", "toy_min_x", "toy_tracker"]
    p.enable("noop")
    removed = p.remove("noop")
    assert removed.id == "noop" and len(p) == 3
    with pytest.raises(ConfigError, match="no stage 'noop'"):
        p.remove("noop")
    with pytest.raises(ConfigError, match="already used"):
        p.append("toy_min_x")
    with pytest.raises(ConfigError, match="give params when inserting by name"):
        p.insert(0, toys.PassThrough(), {"x": 1})


def test_validate_needs_a_tracker_before_object_stages(toy_registry):
    p = build(FULL, toy_registry)
    p.validate()
    p.disable("toy_tracker")
    with pytest.raises(ConfigError, match="'toy_drop_small' \\(object\\) needs an enabled tracker"):
        p.validate()
    p.enable("toy_tracker")
    p.disable("toy_parity")
    with pytest.raises(ConfigError, match="'toy_eject_even' \\(sorter\\) needs an enabled classifier"):
        p.validate()


def test_clone_has_the_same_config_and_its_own_stages(toy_registry):
    p = build(FULL, toy_registry)
    q = p.clone()
    assert q.to_spec() == p.to_spec()
    assert all(a.stage is not b.stage for a, b in zip(p, q))
    q.set("toy_min_x", "min_x", 11)
    assert p["toy_min_x"].config.min_x == 3


def test_reset_reaches_every_stage(toy_registry):
    p = build(FULL, toy_registry)
    p.reset()
    assert p["toy_min_x"].stage.resets == 1 and p["second_cut"].stage.resets == 1


def test_dump_toml_quotes_odd_keys_and_writes_one_line_values():
    text = dump_toml({"pipeline": {"name": "a"}, "stage": [{"use": "s", "params": {"odd key": [1, 2], "t": {"a": 1}}}]})
    assert '"odd key" = [1, 2]' in text and "t = { a = 1 }" in text
    assert tomllib.loads(text)["stage"][0]["params"] == {"odd key": [1, 2], "t": {"a": 1}}


# presets ---------------------------------------------------------------------------


def test_presets_ship_and_build_with_the_installed_stages():
    assert {"freefall", "conveyor"} <= set(presets.names())
    for name in presets.names():
        p = Pipeline.load(name, registry=global_registry)
        p.validate()
        assert p.name == name and p.packetization == {"span_us": 500, "count": None}
        assert p.settings.description
        # a preset rebuilds from its own resolved TOML
        assert Pipeline.from_toml(p.to_toml(), registry=global_registry).to_spec() == p.to_spec()


def test_preset_lookup_errors():
    with pytest.raises(ConfigError, match=r"unknown preset 'frefall'; did you mean 'freefall'\? \(presets: .*freefall"):
        Pipeline.load("frefall")
    with pytest.raises(ConfigError, match="no such pipeline file"):
        Pipeline.load("nowhere/p.toml")
    with pytest.raises(ConfigError, match="is a directory"):
        Pipeline.load(Path(__file__).parent)



_TEXT = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=12)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    count=st.integers(1, 10),
    ratio=st.floats(0.001, 0.999, allow_nan=False),
    flag=st.booleans(),
    label=_TEXT,
    mode=st.sampled_from(["fast", "exact"]),
    sizes=st.lists(st.integers(-(2**40), 2**40), max_size=5),
    limit=st.none() | st.integers(0, 10**9),
    packet=st.one_of(st.tuples(st.just("packet_us"), st.integers(1, 10_000_000)),
                     st.tuples(st.just("packet_events"), st.integers(1, 10_000_000))),
)
def test_any_valid_pipeline_survives_the_toml_round_trip(
    toy_registry, count, ratio, flag, label, mode, sizes, limit, packet
):
    reg = toy_registry  # read only here
    p = Pipeline.from_spec({"pipeline": {packet[0]: packet[1]}, "stage": [{"use": "toy_typed", "id": "t1", "params": {
        "count": count, "ratio": ratio, "flag": flag, "label": label, "mode": mode, "sizes": sizes, "limit": limit}}]},
        registry=reg)
    q = Pipeline.from_toml(p.to_toml(), registry=reg)
    assert q["t1"].config == p["t1"].config
    assert q.packetization == p.packetization
    # and the same values given as --set text come back the same
    r = Pipeline.from_spec({"stage": [{"use": "toy_typed", "id": "t1"}]}, registry=reg)
    r.apply_overrides([f"t1.count={count}", f"t1.ratio={ratio!r}", f"t1.flag={str(flag).lower()}",
                       f"t1.mode={mode}", f"t1.sizes={sizes}", f"t1.limit={'none' if limit is None else limit}"])
    r.set("t1", "label", label)
    assert r["t1"].config == p["t1"].config
