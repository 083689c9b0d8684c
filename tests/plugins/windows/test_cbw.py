"""Contrast-based windowing: the sliding curve equals the paper's Eq. 4 counted per window; known windows are found."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events
from evsort.inspection.objects import ObjectSample
from evsort.plugins.windows import cbw, contrast_curve, full_window, random_window, sample_span, select_window
from evsort.plugins.windows._contrast import SEGMENT, Grid, contrast_of_window_reference, scratch_for, segments


def _random(n, size=8, span=5000, seed=0):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, span, n))
    return Events(t, rng.integers(0, size, n), rng.integers(0, size, n), rng.choice([-1, 1], n), size, size)


@pytest.mark.parametrize("seed", range(12))
def test_curve_equals_the_direct_count_of_every_window(seed):
    rng = np.random.default_rng(100 + seed)
    ev = _random(int(rng.integers(0, 300)), seed=seed)
    window, step, rho = int(rng.integers(50, 2000)), int(rng.integers(1, 400)), int(rng.integers(0, 3))
    starts, counts = contrast_curve(ev, (0, 5000), window_us=window, rho=rho, step_us=step)
    assert starts[0] == 0 and np.all(np.diff(starts) == step) and starts[-1] + window <= 5000
    ref = [contrast_of_window_reference(ev.t, ev.x, ev.y, ev.p, rho, w, w + window) for w in starts]
    assert counts.tolist() == ref


def test_hand_counted_contrast():
    # ON at (1,1); OFF at (2,2) (neighbour, rho 1) 100 us later; OFF at (5,5) alone; ON at (1,1) far later
    ev = Events([0, 100, 150, 900], [1, 2, 5, 1], [1, 2, 5, 1], [1, -1, -1, 1], 8, 8)
    starts, counts = contrast_curve(ev, (0, 1000), window_us=200, rho=1, step_us=100)
    # windows [0,200): events 0 and 1 pair up -> 2; [100,300): only event 1 and the lone one -> 0 ...
    assert starts.tolist() == list(range(0, 801, 100))
    assert counts.tolist() == [2, 0, 0, 0, 0, 0, 0, 0, 0]
    # with rho 0 the diagonal neighbour does not count
    assert contrast_curve(ev, (0, 1000), window_us=200, rho=0, step_us=100)[1].max() == 0


def _burst_in_noise(seed=0, burst_at=12_000, size=40):
    """Sparse noise over 30 ms (few opposite neighbours), and ON/OFF pairs at neighbouring pixels in a 1 ms burst."""
    rng = np.random.default_rng(seed)
    n_noise, n_pairs = 3000, 300
    tn = rng.integers(0, 30_000, n_noise)
    xn, yn = rng.integers(0, size, n_noise), rng.integers(0, size, n_noise)
    pn = np.where((xn // 4 + yn // 4) % 2 == 0, 1, -1)  # polarity constant over 4x4 blocks: few opposite neighbours
    tb = rng.integers(burst_at, burst_at + 1000, n_pairs)
    xb, yb = rng.integers(0, size - 1, n_pairs), rng.integers(0, size, n_pairs)
    t = np.concatenate([tn, tb, tb + 20])
    x = np.concatenate([xn, xb, xb + 1])
    y = np.concatenate([yn, yb, yb])
    p = np.concatenate([pn, np.ones(n_pairs, int), -np.ones(n_pairs, int)])
    o = np.argsort(t, kind="stable")
    return Events(t[o], x[o], y[o], p[o], size, size)


@pytest.mark.parametrize("seed", range(3))
def test_cbw_finds_the_burst(seed):
    ev = _burst_in_noise(seed)
    res = cbw(ev, (0, 30_000), window_us=2500, rho=1, step_us=50)
    t0, t1 = res.best
    assert t1 - t0 == 2500
    assert t0 <= 12_000 and t1 >= 13_020  # the whole burst inside the window
    j = int(np.flatnonzero(res.starts[0] == t0)[0])
    assert res.contrast[0][j] == res.contrast[0].max() >= 600


def test_cbw_on_a_sample_searches_its_fully_visible_span():
    ev = _burst_in_noise(1)
    s = ObjectSample(1, 40, ev, 0, 30_000, np.zeros((0, 5)), fully_visible_us=(14_000, 30_000))
    assert sample_span(s) == (14_000, 30_000)
    t0, _ = cbw(s, window_us=2500).best
    assert t0 >= 14_000  # the burst lies outside the span searched
    assert select_window(s, "cbw", window_us=2500) == cbw(s, window_us=2500).best


def test_n_intervals_give_one_window_each_inside_its_interval():
    ev = _random(2000, size=10, span=20_000, seed=3)
    res = cbw(ev, (0, 20_000), window_us=1000, n_intervals=4, step_us=100)
    assert res.intervals == [(0, 5000), (5000, 10_000), (10_000, 15_000), (15_000, 20_000)]
    for (a, b), (t0, t1), c in zip(res.intervals, res.windows, res.contrast):
        assert a <= t0 and t1 <= b and t1 - t0 == 1000 and len(c) == 41
    assert res.best == res.windows[int(np.argmax(res.best_contrast))]


def test_span_shorter_than_the_window_gives_one_window_at_its_start():
    ev = _random(50, span=300)
    res = cbw(ev, (0, 300), window_us=2500)
    assert res.windows == [(0, 2500)] and len(res.starts[0]) == 1


def test_empty_and_single_events():
    empty = Events.empty(8, 8)
    res = cbw(empty, (0, 10_000), window_us=1000, step_us=500)
    assert res.contrast[0].max() == 0 and res.best == (0, 1000)
    one = Events([5], [1], [1], [1], 8, 8)
    assert cbw(one).best == (5, 2505)
    assert contrast_curve(one, (0, 10), window_us=5, step_us=1)[1].max() == 0


def test_random_window_is_seeded_and_inside_the_span():
    a = [random_window((1000, 9000), window_us=2500, seed=s) for s in range(50)]
    assert a == [random_window((1000, 9000), window_us=2500, seed=s) for s in range(50)]
    assert all(1000 <= t0 and t1 <= 9000 and t1 - t0 == 2500 for t0, t1 in a)
    assert len(set(a)) > 40
    assert random_window((0, 100), window_us=2500) == (0, 2500)


def test_full_window_and_bad_input():
    ev = _random(10, span=1000)
    assert full_window(ev) == (int(ev.t[0]), int(ev.t[-1]) + 1)
    assert full_window((3, 9)) == (3, 9)
    with pytest.raises(ConfigError, match="cbw: expected Events"):
        cbw(np.zeros((10, 4)))
    with pytest.raises(ConfigError, match="window_us must be at least 1"):
        cbw(ev, window_us=0)
    with pytest.raises(ConfigError, match="unknown window method"):
        select_window(ObjectSample(1, 8, ev, 0, 1000, np.zeros((0, 5))), "best")


def _clustered(rng, n, size, span):
    """Bursts of events at a few places and times (many opposite pairs, gaps between bursts), repeated timestamps."""
    centres = rng.integers(0, span, max(1, n // 40))
    t = np.sort(np.clip(rng.choice(centres, n) + rng.integers(-300, 300, n), 0, span - 1))
    if rng.random() < 0.5:
        t = (t // int(rng.integers(1, 60))) * int(rng.integers(1, 60))
        t = np.sort(np.clip(t, 0, span - 1))
    cx, cy = rng.integers(0, size, 2)
    x = np.clip(cx + rng.integers(-3, 4, n), 0, size - 1)
    y = np.clip(cy + rng.integers(-3, 4, n), 0, size - 1)
    on = rng.random()  # uneven polarity mixes: long runs of one polarity, so gaps appear
    return Events(t, x, y, rng.choice([-1, 1], n, p=[1 - on, on]), size, size)


@pytest.mark.parametrize("seed", range(40))
def test_curve_equals_the_brute_force_count_on_random_streams(seed):
    """Random sizes, radii, window lengths, steps that do not divide T, spans starting before or after the first
    event: every window's contrast equals the direct O(n^2) count of Eq. 4."""
    rng = np.random.default_rng(9000 + seed)
    size, span = int(rng.integers(1, 24)), int(rng.integers(1, 8000))
    n = int(rng.integers(0, 600))
    ev = _clustered(rng, n, size, span) if seed % 2 else _random(n, size=size, span=span, seed=seed)
    window, step, rho = int(rng.integers(1, 3000)), int(rng.integers(1, 500)), int(rng.integers(0, 4))
    lo = int(rng.integers(-500, 500))
    starts, counts = contrast_curve(ev, (lo, lo + span), window_us=window, rho=rho, step_us=step)
    ref = [contrast_of_window_reference(ev.t, ev.x, ev.y, ev.p, rho, w, w + window) for w in starts]
    assert counts.tolist() == ref


@pytest.mark.parametrize("rho", [1, 2])
def test_a_wide_roi_gives_the_brute_force_count_too(rho):
    """A 200x200 ROI: two padded planes pass 16-bit cell indices, so the kernel packs 64-bit cell codes."""
    rng = np.random.default_rng(77 + rho)
    ev = _clustered(rng, 500, 200, 6000)
    starts, counts = contrast_curve(ev, (0, 6000), window_us=700, rho=rho, step_us=90)
    ref = [contrast_of_window_reference(ev.t, ev.x, ev.y, ev.p, rho, w, w + 700) for w in starts]
    assert counts.tolist() == ref and max(ref) > 0


@pytest.mark.parametrize("window, rows", [
    # step 50 divides T = 100: one row per bin, kb = ka - 2
    (100, [(0, 0, -2), (2, 1, -1), (3, 2, 0), (4, 3, 1)]),
    # T = 120 = 2 steps + 20 us: kb rises 20 us into each bin, so every bin has two rows
    (120, [(0, 0, -3), (2, 0, -2), (2, 1, -2), (3, 1, -1), (3, 2, -1), (3, 2, 0), (4, 3, 1)]),
])
def test_segment_table_by_hand(window, rows):
    t = np.array([0, 10, 60, 130], np.int64)
    seg = segments(t, Grid(8, 8, 1, window, 0, 50, 1))
    assert [tuple(SEGMENT.describe(r).values()) for r in seg] == rows


def test_scratch_is_reused_per_thread_and_sized_to_the_roi():
    small, wide = Grid(60, 60, 1, 2500, 0, 50, 10), Grid(200, 200, 1, 2500, 0, 50, 10)
    a = scratch_for(1000, small)
    b = scratch_for(10, small)
    assert a.cells.dtype == np.uint16 and a.g0.dtype == np.int32 and len(b.cells) >= 20 and len(b.g0) >= 10
    assert np.shares_memory(a.cells, b.cells) and np.shares_memory(a.g0, b.g0)
    assert scratch_for(10, wide).cells.dtype == np.uint32  # 16-bit cell indices no longer fit
    other = []
    thread = threading.Thread(target=lambda: other.append(scratch_for(10, wide)))
    thread.start()
    thread.join()
    assert not np.shares_memory(other[0].cells, scratch_for(10, wide).cells)
