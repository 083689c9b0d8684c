"""Representation functions: known values on hand-made events, empty and single-event input, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events
from evsort.inspection.objects import ObjectSample
from evsort.plugins import representations as R

from .conftest import make, random_events


def test_histogram_counts_per_polarity():
    ev = make([(0, 1, 2, 1), (5, 1, 2, 1), (6, 1, 2, -1), (9, 5, 4, -1)])
    h = R.histogram(ev)
    assert h.shape == (2, 5, 6) and h.dtype == np.float32
    assert h[1, 2, 1] == 2 and h[0, 2, 1] == 1 and h[0, 4, 5] == 1 and h.sum() == 4


def test_time_surface_decays_from_each_polaritys_last_event():
    ev = make([(0, 1, 1, 1), (500, 1, 1, 1), (800, 2, 3, -1)])
    ts = R.time_surface(ev, tau_us=1000.0, t_ref=1500)
    assert ts.shape == (2, 5, 6) and ts.dtype == np.float32
    assert ts[1, 1, 1] == pytest.approx(math.exp(-1.0))
    assert ts[0, 3, 2] == pytest.approx(math.exp(-0.7))
    assert np.count_nonzero(ts) == 2
    # default read-out: the last event
    assert R.time_surface(ev, tau_us=1000.0)[0, 3, 2] == pytest.approx(1.0)


def test_recency_is_polarity_agnostic_and_read_through_a_table():
    ev = make([(0, 1, 1, 1), (10_000, 1, 1, -1), (20_000, 3, 2, 1)])
    img = R.recency(ev, ts_us=20_000, i_max=255, t_ref=30_000)
    assert img.shape == (5, 6) and img.dtype == np.uint8
    assert img[1, 1] == round(255 * math.exp(-1.0))  # the OFF event at 10 ms is the pixel's latest
    assert img[2, 3] == round(255 * math.exp(-0.5))
    assert np.count_nonzero(img) == 2
    lut = R.recency_lut(20_000.0, 255)
    assert lut[0] == 255 and lut[-1] == 0 and lut[-2] >= 0
    far = R.recency(ev, ts_us=20_000, t_ref=10_000_000)
    assert far.max() == 0


def test_voxel_grid_bilinear_in_time_e2vid_convention():
    ev = make([(0, 0, 0, 1), (250, 1, 0, -1), (1000, 2, 0, 1)])
    v = R.voxel_grid(ev, n_bins=5)
    assert v.shape == (5, 5, 6) and v.dtype == np.float32
    assert v[0, 0, 0] == 1.0 and v[4, 0, 2] == 1.0  # first and last event on the first and last bin
    assert v[1, 0, 1] == pytest.approx(-1.0)  # 250 of 1000 us -> tau 1.0 exactly
    ev2 = make([(0, 0, 0, 1), (125, 1, 0, 1), (1000, 2, 0, 1)])
    v2 = R.voxel_grid(ev2, n_bins=5)
    assert v2[0, 0, 1] == pytest.approx(0.5) and v2[1, 0, 1] == pytest.approx(0.5)
    assert v2.sum() == pytest.approx(3.0)


def test_voxel_grid_single_and_simultaneous_events_land_in_bin_zero():
    v = R.voxel_grid(make([(7, 1, 1, -1), (7, 2, 1, 1)]), n_bins=3)
    assert v[0, 1, 1] == -1.0 and v[0, 1, 2] == 1.0 and np.count_nonzero(v[1:]) == 0


def test_spikes_bins_and_counts():
    ev = make([(0, 0, 0, 1), (99, 0, 0, 1), (100, 1, 0, -1), (999, 2, 0, 1)])
    s = R.spikes(ev, n_bins=10, t_start=0, t_end=1000)
    assert s.shape == (10, 2, 5, 6) and s.dtype == np.uint8
    assert s[0, 1, 0, 0] == 1 and s[1, 0, 0, 1] == 1 and s[9, 1, 0, 2] == 1 and s.sum() == 3
    c = R.spikes(ev, n_bins=10, t_start=0, t_end=1000, count=True)
    assert c[0, 1, 0, 0] == 2 and c.dtype == np.uint16
    # default span: first event to last event + 1
    assert R.spikes(ev, n_bins=1000).sum() == 4


def test_reconstruction_complementary_filter():
    alpha = 400.0  # per s
    ev = make([(0, 1, 1, 1), (1000, 1, 1, 1), (1000, 3, 3, -1)])
    raw = R.reconstruction(ev, alpha_per_s=alpha, sigma=10.0, t_ref=2000, output="raw")
    a = alpha * 1e-6
    on = (10.0 * math.exp(-a * 1000) + 10.0) * math.exp(-a * 1000)
    assert raw[1, 1] == pytest.approx(128.0 + on, rel=1e-6)
    assert raw[3, 3] == pytest.approx(128.0 - 10.0 * math.exp(-a * 1000), rel=1e-6)
    assert raw[0, 0] == 128.0
    u8 = R.reconstruction(ev, alpha_per_s=alpha, sigma=10.0, t_ref=2000, output="uint8")
    assert u8.dtype == np.uint8 and u8[1, 1] == round(128 + on) and u8[0, 0] == 128
    f = R.reconstruction(ev, alpha_per_s=alpha, sigma=10.0, t_ref=2000)
    assert f.dtype == np.float32 and f[1, 1] == 1.0 and f[0, 0] == 0.5 and 0.0 <= f.min() < 0.5


def test_reconstruction_state_gives_the_same_image_packet_by_packet():
    ev = random_events(2000, seed=4)
    whole = R.reconstruction(ev, t_ref=6000, output="raw")
    state = R.ReconstructionState(ev.width, ev.height)
    for a, b in ((0, 1), (1, 700), (700, 701), (701, 2000)):
        state.update(ev[a:b])
    np.testing.assert_array_equal(state.image(6000, "raw"), whole)


def _hats_reference(ev, cell, rho, tau, memory, decay):
    """HATS by its definition, event by event (no shortcuts)."""
    gw, gh = R.hats_grid(ev.width, ev.height, cell)
    s = 2 * rho + 1
    hist = np.zeros((gw * gh, 2, s, s))
    counts = np.zeros((gw * gh, 2))
    t, x, y = ev.t.astype(np.int64), ev.x.astype(np.int64), ev.y.astype(np.int64)
    pol = (ev.p > 0).astype(int)
    for i in range(len(ev)):
        c = (y[i] // cell) * gw + x[i] // cell
        counts[c, pol[i]] += 1
        hist[c, pol[i], rho, rho] += 1
        for j in range(i):
            if pol[j] != pol[i] or (y[j] // cell) * gw + x[j] // cell != c:
                continue
            dx, dy, dt = x[j] - x[i], y[j] - y[i], t[i] - t[j]
            if abs(dx) > rho or abs(dy) > rho or (memory is not None and dt > memory):
                continue
            v = math.exp(-dt / tau) if decay == "exp" else max(0.0, 1 - dt / (3 * tau))
            hist[c, pol[i], dy + rho, dx + rho] += v
    return hist / np.maximum(counts, 1)[:, :, None, None]


@pytest.mark.parametrize("decay", ["exp", "lin"])
@pytest.mark.parametrize("memory", [None, 700])
@pytest.mark.parametrize("cell,rho", [(3, 1), (5, 2), (4, 1), (2, 0)])
def test_hats_equals_its_definition(decay, memory, cell, rho):
    ev = random_events(400, width=11, height=8, seed=cell + rho)
    got = R.hats(ev, cell_size=cell, rho=rho, tau_us=300.0, memory_us=memory, decay=decay)
    gw, gh = R.hats_grid(11, 8, cell)
    assert got.shape == (gw * gh, 2, 2 * rho + 1, 2 * rho + 1) and got.dtype == np.float32
    np.testing.assert_allclose(got, _hats_reference(ev, cell, rho, 300.0, memory, decay), atol=1e-6)


def test_hats_exponent_rebase_over_a_long_stream():
    ev = random_events(300, width=6, height=6, span_us=2_000_000, seed=9)
    got = R.hats(ev, tau_us=50.0, memory_us=None)  # exp(t / tau) would pass e^709 without rebasing
    np.testing.assert_allclose(got, _hats_reference(ev, 3, 1, 50.0, None, "exp"), atol=1e-6)


def test_hats_image_layout():
    hist = np.arange(4 * 2 * 3 * 3, dtype=np.float32).reshape(4, 2, 3, 3)  # 6x6 ROI, cells of 3: 2x2 cells
    img = R.hats_image(hist, 6, 6, 3)
    assert img.shape == (2, 6, 6)
    assert img[1, 3 + 2, 0 + 1] == hist[2, 1, 2, 1]  # cell (cx 0, cy 1) = 2
    assert img[0, 0 + 1, 3 + 0] == hist[1, 0, 1, 0]
    with pytest.raises(ConfigError, match="hats_image: expected histograms of shape \\(4, 2, S, S\\)"):
        R.hats_image(hist[:3], 6, 6, 3)


def test_matrixlstm_input_packs_by_pixel_in_time_order():
    ev = make([(0, 2, 0, 1), (100, 0, 1, -1), (300, 2, 0, -1), (1000, 2, 0, 1)])
    seq = R.matrixlstm_input(ev)
    assert seq.pixels.tolist() == [2, 6]  # (x 2, y 0) and (x 0, y 1) on a 6-wide ROI
    assert seq.offsets.tolist() == [0, 3, 4] and seq.lengths.tolist() == [3, 1]
    np.testing.assert_allclose(seq.features, [[1, 0.0], [-1, 0.3], [1, 0.7], [-1, 0.1]], rtol=1e-6)
    assert seq.features.dtype == np.float32
    pad, lengths = seq.padded()
    assert pad.shape == (2, 3, 2) and lengths.tolist() == [3, 1]
    np.testing.assert_array_equal(pad[1, 1:], 0)
    last2, l2 = seq.padded(max_len=2)
    np.testing.assert_allclose(last2[0], seq.features[1:3])
    img = seq.scatter(np.array([[1.0, 2.0], [3.0, 4.0]]))
    assert img.shape == (2, 5, 6) and img[0, 0, 2] == 1.0 and img[1, 1, 0] == 4.0 and img.sum() == 10


ALL = {
    "histogram": lambda e: R.histogram(e),
    "time_surface": lambda e: R.time_surface(e, t_ref=9000),
    "recency": lambda e: R.recency(e, t_ref=9000),
    "voxel_grid": lambda e: R.voxel_grid(e, t_start=0, t_end=9000),
    "spikes": lambda e: R.spikes(e, t_start=0, t_end=9000),
    "reconstruction": lambda e: R.reconstruction(e, t_ref=9000),
    "hats": lambda e: R.hats(e),
    "matrixlstm_input": lambda e: R.matrixlstm_input(e, t_start=0, t_end=9000).features,
}


@pytest.mark.parametrize("name", sorted(ALL))
def test_empty_and_single_event_input(name):
    f = ALL[name]
    empty = f(Events.empty(12, 9))
    one = f(make([(100, 3, 4, 1)], 12, 9))
    assert empty.dtype == one.dtype
    if name != "matrixlstm_input":
        assert empty.shape == one.shape
        assert np.count_nonzero(empty - (0.5 if name == "reconstruction" else 0)) == 0
        assert np.count_nonzero(one) >= 1
    else:
        assert empty.shape == (0, 2) and one.shape == (1, 2)


@pytest.mark.parametrize("name", sorted(ALL))
def test_wrong_input_is_a_config_error(name):
    with pytest.raises(ConfigError, match="expected Events"):
        ALL[name](np.zeros((10, 4)))


def test_bad_parameters_are_config_errors():
    ev = random_events(10)
    with pytest.raises(ConfigError, match="hats: the surface"):
        R.hats(ev, cell_size=2, rho=1)
    with pytest.raises(ConfigError, match="voxel_grid: n_bins"):
        R.voxel_grid(ev, n_bins=0)
    with pytest.raises(ConfigError, match="unknown convention"):
        R.voxel_grid(ev, convention="zhu")
    with pytest.raises(ConfigError, match="tau_us must be > 0"):
        R.time_surface(ev, tau_us=0)
    with pytest.raises(ConfigError, match="i_max"):
        R.recency(ev, i_max=300)
    with pytest.raises(ConfigError, match="unknown output"):
        R.reconstruction(ev, output="png")
    with pytest.raises(ConfigError, match="t_end 5 is before t_start 9"):
        R.spikes(ev, t_start=9, t_end=5)


def test_a_sample_uses_its_window():
    ev = random_events(600, span_us=9000, seed=2)
    s = ObjectSample(1, 12, ev.with_sensor(12, 9), 0, 9000, np.zeros((0, 5)), window_us=(2000, 4500))
    inside = ev.time_slice(2000, 4500)
    np.testing.assert_array_equal(R.histogram(s), R.histogram(inside))
    np.testing.assert_array_equal(R.time_surface(s), R.time_surface(inside, t_ref=4500))
    np.testing.assert_array_equal(R.voxel_grid(s), R.voxel_grid(inside, t_start=2000, t_end=4500))


@settings(max_examples=25, deadline=None)
@given(cuts=st.lists(st.integers(0, 400), max_size=6), seed=st.integers(0, 1000))
def test_every_representation_ignores_packet_cuts_upstream(cuts, seed):
    ev = random_events(400, span_us=9000, seed=seed)
    bounds = [0, *sorted(cuts), len(ev)]
    joined = Events.concatenate([ev[a:b] for a, b in zip(bounds[:-1], bounds[1:])], ev.width, ev.height)
    for name, f in ALL.items():
        np.testing.assert_array_equal(f(joined), f(ev), err_msg=name)
    state = R.ReconstructionState(ev.width, ev.height)
    for a, b in zip(bounds[:-1], bounds[1:]):
        state.update(ev[a:b])
    np.testing.assert_array_equal(state.image(9000), R.reconstruction(ev, t_ref=9000))
