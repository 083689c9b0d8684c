"""The filter stages through the registry, TOML pipelines, the runner and `evsort filter`."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.app.cli.main import main
from evsort.inspection.events import Events
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.registry import registry
from evsort.inspection.runner import Runner
from evsort.plugins.filters import HotPixelMask, RegionOfInterest
from evsort.plugins.filters.noise import stc_filter

NAMES = {
    "hot_pixels": "HotPixelFilter",
    "stc": "SpatioTemporalFilter",
    "background_activity": "BackgroundActivityFilter",
    "refractory": "RefractoryFilter",
    "roi": "RegionOfInterest",
    "polarity": "PolaritySelect",
    "subsample": "BitShiftSubsample",
}


def test_every_stage_is_registered_through_entry_points():
    for name, cls in NAMES.items():
        assert registry.get(name).__name__ == cls


def _toml(mask_path) -> str:
    return f"""
[pipeline]
name = "clean"
packet_us = 500

[[stage]]
use = "hot_pixels"
[stage.params]
mask = "{mask_path}"

[[stage]]
use = "roi"
[stage.params]
x0 = 2
y0 = 1
x1 = 17
y1 = 13

[[stage]]
use = "stc"
[stage.params]
k = 2
dt_us = 800
"""


def test_toml_round_trip_and_runner_match_direct_calls(tmp_path, stream):
    e = stream(n=6000, width=20, height=15, span_us=30_000, seed=5)
    mask = HotPixelMask(20, 15, [[10, 7], [9, 7]])
    mpath = mask.save(tmp_path / "mask.json")
    pipe = Pipeline.from_toml(_toml(mpath))
    again = Pipeline.from_toml(pipe.to_toml())
    assert again.to_toml() == pipe.to_toml()
    assert [s.use for s in again] == ["hot_pixels", "roi", "stc"]
    assert again["stc"].config.dt_us == 800 and again["roi"].config.x1 == 17

    got = [r.packet.events for r in Runner(pipe).run(e) if r.packet is not None]
    got = Events.concatenate(got, 20, 15)
    keep = ~mask.as_image()[e.y, e.x]
    roi = RegionOfInterest(x0=2, y0=1, x1=17, y1=13).region(20, 15)[e.y, e.x]
    want = stc_filter(e[keep & roi], dt_us=800, k=2)
    assert got == want and 0 < len(got) < len(e)


def test_override_with_invalid_value_names_stage_field_and_range(tmp_path):
    from evsort.inspection.errors import ConfigError

    pipe = Pipeline.from_toml(_toml(HotPixelMask(20, 15).save(tmp_path / "m.json")))
    with pytest.raises(ConfigError, match=r"stc\.k.*>= 1"):
        pipe.override("stc.k=0")


@pytest.mark.real_data
def test_evsort_filter_on_a_real_file(real, tmp_path):
    src = real("npy/edat24_davis240c_pick_example_events.npy")
    mask = tmp_path / "mask.json"
    assert main(["calibrate", "hot-pixels", str(src), "--rate-hz", "80", "--sigma", "0", "--out", str(mask)]) == 0
    cfg = tmp_path / "p.toml"
    cfg.write_text(
        f'[pipeline]\nname = "t"\n\n[[stage]]\nuse = "stc"\n[stage.params]\nk = 2\nhot_pixel_mask = "{mask}"\n'
    )
    out = tmp_path / "out.npz"
    assert main(["filter", str(src), str(out), "--config", str(cfg), "--set", "stc.dt_us=1500"]) == 0

    from evsort.inspection.io import open_recording

    with open_recording(out) as r:
        got = r.read_all().events
    with open_recording(src) as r:
        e = r.read_all().events
    want = stc_filter(e, dt_us=1500, k=2, hot=HotPixelMask.load(mask))
    assert np.array_equal(got.t, want.t) and np.array_equal(got.x, want.x) and np.array_equal(got.p, want.p)
    assert 0.2 * len(e) < len(got) < 0.95 * len(e)


@pytest.mark.parametrize("preset", ["conveyor", "freefall"])
def test_preset_mask_on_the_stc_stage_equals_the_hot_pixel_stage(tmp_path, stream, preset):
    """The presets' two ways of giving a hot-pixel mask (their comments name both) keep the same events."""
    e = stream(n=20_000, width=346, height=260, span_us=40_000, seed=9)
    xy = np.stack([e.x[:6], e.y[:6]], axis=1)  # pixels that do fire
    mask = HotPixelMask(346, 260, xy).save(tmp_path / "mask.json")

    def filtered(override: str) -> Events:
        pipe = Pipeline.load(preset)
        pipe.override(override)
        for step in pipe:
            step.enabled = step.kind.value == "filter"
        return Events.concatenate([r.packet.events for r in Runner(pipe).run(e) if r.packet is not None], 346, 260)

    two = filtered(f"hot_pixels.mask={mask}")
    one = filtered(f"stc.hot_pixel_mask={mask}")
    assert one == two
    assert 0 < len(one) < len(e) and not np.isin(one.y.astype(int) * 346 + one.x, xy[:, 1] * 346 + xy[:, 0]).any()


def _filters_only(pipe: Pipeline) -> Pipeline:
    for step in pipe:
        step.enabled = step.kind.value == "filter"
    return pipe


@pytest.mark.parametrize("preset", ["conveyor", "freefall"])
def test_runner_runs_hot_pixels_inside_stc_with_the_same_events(tmp_path, stream, preset, monkeypatch):
    """The runner lets stc take over the hot_pixels stage in front (one pass); counting runs them apart."""
    e = stream(n=30_000, width=346, height=260, span_us=60_000, seed=11)
    xy = np.stack([e.x[:8], e.y[:8]], axis=1)
    mask = HotPixelMask(346, 260, xy).save(tmp_path / "mask.json")
    pipe = _filters_only(Pipeline.load(preset))
    pipe.override(f"hot_pixels.mask={mask}")
    calls = []
    hp = pipe["hot_pixels"].stage
    real_process = type(hp).process
    monkeypatch.setattr(type(hp), "process", lambda self, pk: calls.append(1) or real_process(self, pk))

    def run(**kw) -> Events:
        return Events.concatenate(
            [r.packet.events for r in Runner(pipe, **kw).run(e) if r.packet is not None], 346, 260
        )

    apart = run(counts=True)
    assert calls  # counting: every stage on its own
    calls.clear()
    fused = run()
    assert not calls  # the hot_pixels call was skipped
    assert fused == apart
    assert 0 < len(fused) < len(e) and not np.isin(fused.y.astype(int) * 346 + fused.x, xy[:, 1] * 346 + xy[:, 0]).any()


def test_only_a_direct_neighbour_is_taken_over(tmp_path, stream, monkeypatch):
    """hot_pixels, roi, stc: stc does not take over hot_pixels across roi; the events still match."""
    e = stream(n=6000, width=20, height=15, span_us=30_000, seed=5)
    mask = HotPixelMask(20, 15, [[10, 7], [9, 7]])
    pipe = Pipeline.from_toml(_toml(mask.save(tmp_path / "mask.json")))
    hp = pipe["hot_pixels"].stage
    calls = []
    real_process = type(hp).process
    monkeypatch.setattr(type(hp), "process", lambda self, pk: calls.append(1) or real_process(self, pk))
    got = Events.concatenate([r.packet.events for r in Runner(pipe).run(e) if r.packet is not None], 20, 15)
    assert calls
    pipe.move("roi", 0)  # now hot_pixels feeds stc directly
    calls.clear()
    moved = Events.concatenate([r.packet.events for r in Runner(pipe).run(e) if r.packet is not None], 20, 15)
    assert not calls and moved == got


def test_masks_changed_while_running_reach_the_fused_pass(stream):
    """hot_pixels.set_mask while running (what the GUI does): the stc pass drops the new pixels from then on."""
    e = stream(n=20_000, width=60, height=40, span_us=40_000, seed=4)
    hot = (int(e.x[0]), int(e.y[0]))
    pipe = Pipeline()
    pipe.append("hot_pixels")
    pipe.append("stc", {"k": 1, "dt_us": 5000})
    runner = Runner(pipe)
    half = int(e.t[0] + e.t[-1]) // 2
    seen_before = seen_after = 0
    for r in runner.run(e):
        if r.packet is None:
            continue
        ev = r.packet.events
        at_hot = int(((ev.x == hot[0]) & (ev.y == hot[1])).sum())
        if r.packet.t_end <= half:
            seen_before += at_hot
        elif r.packet.t_start >= half + 5000:
            seen_after += at_hot
        if r.packet.t_start <= half < r.packet.t_end:
            pipe["hot_pixels"].stage.set_mask(HotPixelMask(60, 40, [hot]))
    assert seen_before > 0 and seen_after == 0
