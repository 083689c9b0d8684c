"""Hot-pixel learning: the rule on made counts, spans, real DAVIS240C recordings and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evsort.app.cli.main import main
from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events, RecordingChunk
from evsort.plugins.filters import HotPixelMask
from evsort.plugins.filters.calibration import (
    count_events,
    hot_pixel_rule,
    learn_hot_pixels,
)

HOT = [(3, 4), (17, 0), (39, 29)]


def noisy_stream(seconds=2.0, width=40, height=30, noise_hz=2.0, hot_hz=(300.0, 80.0, 40.0), seed=0) -> Events:
    """Poisson background on every pixel plus three hot pixels at known rates."""
    rng = np.random.default_rng(seed)
    span = int(seconds * 1e6)
    n = rng.poisson(noise_hz * width * height * seconds)
    t = [rng.integers(0, span, n)]
    x = [rng.integers(0, width, n)]
    y = [rng.integers(0, height, n)]
    for (hx, hy), r in zip(HOT, hot_hz):
        m = rng.poisson(r * seconds)
        t.append(rng.integers(0, span, m))
        x.append(np.full(m, hx))
        y.append(np.full(m, hy))
    t = np.concatenate(t)
    o = np.argsort(t, kind="stable")
    return Events(t[o], np.concatenate(x)[o], np.concatenate(y)[o], np.ones(len(t)), width, height)


def test_robust_rule_finds_the_planted_hot_pixels():
    e = noisy_stream()
    rep = learn_hot_pixels(e)
    assert sorted(map(tuple, rep.mask.pixels.tolist())) == sorted(HOT)
    assert (rep.mask.width, rep.mask.height) == (40, 30)
    rates = dict(zip(map(tuple, rep.mask.pixels.tolist()), rep.mask.rates_hz))
    assert rates[(3, 4)] == pytest.approx(300, rel=0.15)
    assert rep.top(3)[0][:2] == (3, 4)
    assert "median" in rep.mask.method and "sigma" in rep.thresholds


def test_rate_threshold_and_both_rules_together():
    e = noisy_stream()
    assert sorted(map(tuple, learn_hot_pixels(e, rate_hz=60, sigma=None).mask.pixels.tolist())) == [(3, 4), (17, 0)]
    # both enabled: a pixel must pass both
    assert learn_hot_pixels(e, rate_hz=200, sigma=5).mask.pixels.tolist() == [[3, 4]]


def test_span_selection_counts_only_that_span():
    e = noisy_stream(seconds=2.0)
    pc = count_events(e, from_s=0.5, to_s=1.5)
    inside = e.time_slice(int(e.t[0]) + 500_000, int(e.t[0]) + 1_500_000)
    assert pc.events == len(inside) and pc.counts.sum() == len(inside)
    assert pc.duration_s == pytest.approx(1.0)
    # streamed in chunks, the same counts
    chunks = [RecordingChunk(e[i : i + 777]) for i in range(0, len(e), 777)]
    assert np.array_equal(count_events(chunks, from_s=0.5, to_s=1.5).counts, pc.counts)
    with pytest.raises(ConfigError, match="empty span"):
        count_events(e, from_s=1.0, to_s=0.5)
    with pytest.raises(ConfigError, match="no events in the calibration span"):
        count_events(e, from_s=50, to_s=60)


def test_min_count_guard_and_mad_zero_floor():
    counts = np.zeros((10, 10), np.int64)
    counts[0, :] = 1  # most active pixels fire once: MAD = 0
    counts[5, 5] = 3  # a few events, far above "median + sigma * 0"
    counts[7, 7] = 40
    hot, info = hot_pixel_rule(counts, 1.0, sigma=5.0, min_count=5)
    assert info["mad"] == 0 and info["scale"] == 1.0
    assert np.argwhere(hot).tolist() == [[7, 7]]
    hot, _ = hot_pixel_rule(counts, 1.0, sigma=1.0, min_count=1)
    assert np.argwhere(hot).tolist() == [[5, 5], [7, 7]]
    with pytest.raises(ConfigError, match=r"rate threshold \(--rate-hz\)"):
        hot_pixel_rule(counts, 1.0, sigma=None)
    with pytest.raises(ConfigError, match="min-count"):
        hot_pixel_rule(counts, 1.0, min_count=0)


@pytest.mark.real_data
def test_learned_on_a_real_davis240c_recording_and_found_in_another(real):
    """The EDAT24 'screw' and 'pick' recordings come from the same DAVIS240C.

    Over the first 0.3 s of 'screw' six pixels fire at 100 Hz or more; they are
    isolated pixels (no neighbour comes close). The same camera's 'pick'
    recording has its three busiest pixels among them.
    """
    rep = learn_hot_pixels(real("npy/edat24_davis240c_screw_example_events.npy"), to_s=0.3, rate_hz=100, sigma=None)
    assert rep.mask.pixels.tolist() == [[27, 0], [63, 10], [153, 39], [138, 43], [12, 65], [29, 131]]
    assert rep.counts.duration_s == pytest.approx(0.3)
    # an open Reader works the same (what the GUI hands over), and is left open for its owner
    from evsort.inspection.io import open_recording

    with open_recording(real("npy/edat24_davis240c_pick_example_events.npy")) as reader:
        pick = count_events(reader)
        assert pick.events == 118558 and pick.counts.shape == (180, 240)
    busiest = np.argsort(pick.counts.reshape(-1))[::-1][:3]
    assert pick.counts.reshape(-1)[busiest].tolist() == [287, 178, 116]
    for f in busiest:
        assert (int(f % 240), int(f // 240)) in rep.mask
    # hot pixels stand alone: every neighbour fires far less
    c = rep.counts.counts
    for x, y in rep.mask.pixels.tolist():
        block = c[max(y - 1, 0) : y + 2, max(x - 1, 0) : x + 2].copy()
        own = c[y, x]
        block[block == own] = 0
        assert block.max() * 3 < own


@pytest.mark.real_data
def test_cli_writes_the_mask_and_lists_offenders(real, tmp_path, capsys):
    out = tmp_path / "mask.json"
    src = str(real("npy/edat24_davis240c_screw_example_events.npy"))
    rc = main(["calibrate", "hot-pixels", src, "--to-s", "0.3", "--rate-hz", "100", "--sigma", "0", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "6 hot pixels of 240x180" in text and "63" in text and "253.3" in text
    d = json.loads(out.read_text())
    assert d["width"] == 240 and len(d["pixels"]) == 6 and len(d["rates_hz"]) == 6
    # merging into an existing mask keeps the old pixels
    old = HotPixelMask(240, 180, [[0, 179]]).save(tmp_path / "old.json")
    rc = main(["calibrate", "hot-pixels", src, "--to-s", "0.3", "--rate-hz", "100", "--sigma", "0",
               "--merge", str(old), "--out", str(out)])
    assert rc == 0 and len(HotPixelMask.load(out)) == 7


def test_cli_errors_are_one_line(tmp_path, capsys):
    rc = main(["calibrate", "hot-pixels", str(tmp_path / "missing.raw"), "--out", str(tmp_path / "m.json")])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("evsort: error:") and err.count("\n") == 1


@pytest.mark.real_data
def test_camera_serial_comes_from_the_file(real, tmp_path):
    src = real("aedat4/davis346_trimmed_eventvisionlib_sample.aedat4")
    rep = learn_hot_pixels(src, sigma=5)
    assert rep.mask.camera_serial == "DAVIS346_00000002"
    assert (rep.mask.width, rep.mask.height) == (346, 260)
    assert learn_hot_pixels(src, sigma=5, camera_serial="mine").mask.camera_serial == "mine"
    path = rep.mask.save(tmp_path / "m.json")
    assert json.loads(path.read_text())["camera_serial"] == "DAVIS346_00000002"


@pytest.mark.real_data
def test_same_hot_pixels_in_two_davis240c_aedat2_recordings(real):
    """PyAedatTools' IMU_rotDisk and IMU_translBoxes come from one DAVIS240C, two days apart.

    With both rules (rate >= 10 Hz and median + 5 robust sigma) the rotating-disk
    recording yields exactly four pixels (14–55 Hz); the boxes recording flags the
    same four (plus two adjacent scene pixels, which a static scene would not have).
    """
    disk = learn_hot_pixels(real("aedat2/davis240c_IMU_rotDisk.aedat"), rate_hz=10, sigma=5)
    assert disk.mask.pixels.tolist() == [[77, 42], [9, 101], [34, 120], [231, 178]]
    assert disk.mask.rates_hz.min() > 10 and disk.mask.rates_hz.max() == pytest.approx(169 / disk.counts.duration_s)
    boxes = learn_hot_pixels(real("aedat2/davis240c_IMU_translBoxes.aedat"), rate_hz=10, sigma=5)
    assert all(tuple(xy) in boxes.mask for xy in disk.mask.pixels.tolist())
    assert len(disk.mask.merge(boxes.mask)) == 6
