"""Known-answer tests of the mean-shift tracker's detection kernels (plugins/tracking/_density.py)."""

import math

import numpy as np
import pytest

from evsort.plugins.tracking import _density as D
from evsort.plugins.tracking._layout import PARAMS, PacketTables


def test_time_weight_table_is_the_temporal_gaussian():
    lut = D.time_weight_table(1000.0, 2000)
    age = np.arange(2000)
    assert np.allclose(lut, np.exp(-0.5 * (age / 1000.0) ** 2), rtol=1e-15, atol=0)


def test_cell_table_maps_columns_then_rows():
    cells = D.cell_table(10, 7, 4)
    assert cells.tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2] + [0, 0, 0, 0, 1, 1, 1]


def _packet(rng, n=700, width=50, height=30, t_end=10_500, span=500):
    x = rng.integers(0, width, n).astype(np.uint16)
    y = rng.integers(0, height, n).astype(np.uint16)
    t = np.sort(rng.integers(t_end - span, t_end, n)).astype(np.int64)
    return x, y, t


@pytest.mark.parametrize("cell", [1, 3, 4, 7, 16])
def test_binning_matches_a_numpy_reference_and_leaves_the_grid_zero(cell):
    rng = np.random.default_rng(7)
    width, height, tau, t_end = 50, 30, 300.0, 10_500
    x, y, t = _packet(rng, width=width, height=height, t_end=t_end)
    gw, gh = -(-width // cell), -(-height // cell)
    grid = np.zeros((D.GROWS, gw * gh))
    touched = np.zeros(gw * gh, np.int64)
    # a table shorter than the packet: the older events take the exp fallback
    lut = D.time_weight_table(tau, 200)
    params = np.zeros(PARAMS.size)
    params[PARAMS.offset("w")], params[PARAMS.offset("h")], params[PARAMS.offset("tscale")] = width, height, tau
    tables = PacketTables(params, lut, D.cell_table(width, height, cell), grid, touched)
    k = D.bin_packet(x, y, t, t_end, tables, gw, True)
    cn, cw, cpx, cpy, cwt, ccx, ccy = D.occupied_cells(grid, touched, k, gw)
    assert not grid.any()

    age = (t_end - t).astype(float)
    w = np.exp(-0.5 * (age / tau) ** 2)
    flat = (y // cell).astype(int) * gw + (x // cell).astype(int)
    cells = np.unique(flat)
    assert k == len(cells) and sorted(ccy.astype(int) * gw + ccx.astype(int)) == cells.tolist()
    order = np.argsort(ccy * gw + ccx)
    ref_n = np.bincount(flat, minlength=gw * gh)[cells]
    ref_w = np.bincount(flat, w, minlength=gw * gh)[cells]
    ref_wx = np.bincount(flat, w * x, minlength=gw * gh)[cells]
    ref_wy = np.bincount(flat, w * y, minlength=gw * gh)[cells]
    ref_wt = np.bincount(flat, w * age, minlength=gw * gh)[cells]
    assert np.array_equal(cn[order], ref_n)
    assert np.allclose(cw[order], ref_w, rtol=1e-12)
    assert np.allclose(cpx[order], ref_wx / ref_w, rtol=1e-12)
    assert np.allclose(cpy[order], ref_wy / ref_w, rtol=1e-12)
    assert np.allclose(cwt[order], ref_wt, rtol=1e-12)


def test_density_seeds_are_local_block_maxima_in_raster_order():
    # 3x3 blocks of 2 cells on a 12x6 cell grid: a strong block at (1, 0), a weaker one at (4, 2)
    cn = np.array([40, 10, 30, 5, 3])
    ccx = np.array([2.0, 3.0, 9.0, 8.0, 0.0])
    ccy = np.array([0.0, 1.0, 4.0, 5.0, 5.0])
    seeds = D.density_seeds(cn, ccx, ccy, 12, 6, 2, 20)
    # block (bx, by) has its centre at cell ((bx + 0.5) * 2 - 0.5, ...)
    assert seeds.tolist() == [[2.5, 0.5], [8.5, 4.5]]


def test_exp_neg_is_exp_to_the_last_bits():
    a = np.linspace(0.0, 4.5, 200_001)
    got = np.array([D._exp_neg(v) for v in a[::97]])
    want = np.exp(-a[::97])
    assert np.max(np.abs(got - want) / want) < 5e-15


def test_kernel_sums_match_a_direct_sum():
    rng = np.random.default_rng(3)
    px, py, w = rng.uniform(0, 100, 80), rng.uniform(0, 100, 80), rng.uniform(0.1, 3, 80)
    sigma = 12.0
    inv2, cut2 = 1 / (2 * sigma**2), 9 * sigma**2
    d2 = (px - 40) ** 2 + (py - 55) ** 2
    k = np.where(d2 <= cut2, w * np.exp(-d2 * inv2), 0.0)
    sw, sx, sy = D._kernel_sums(px, py, w, 80, 40.0, 55.0, inv2, cut2)
    assert np.allclose([sw, sx, sy], [k.sum(), (k * px).sum(), (k * py).sum()], rtol=1e-13)


def test_mean_shift_climbs_to_the_blob():
    # cells on a symmetric ring of weights around (30, 20) plus a far-away decoy
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    cpx = np.concatenate([30 + 6 * np.cos(ang), [90.0]])
    cpy = np.concatenate([20 + 6 * np.sin(ang), [90.0]])
    cw = np.concatenate([np.full(24, 2.0), [1.0]])
    modes = D.mean_shift(cw, cpx, cpy, np.array([[24.0, 17.0]]), 8.0, 50, 1e-4)
    assert np.allclose(modes[0], [30.0, 20.0], atol=1e-3)


def _disc(rng, cx, cy, r, n, t_end):
    ang = rng.uniform(0, 2 * np.pi, n)
    rad = r * np.sqrt(rng.uniform(0, 1, n))
    x = np.round(cx + rad * np.cos(ang)).astype(np.uint16)
    y = np.round(cy + rad * np.sin(ang)).astype(np.uint16)
    t = np.sort(rng.integers(t_end - 500, t_end, n)).astype(np.int64)
    return x, y, t


def test_extent_centres_find_two_discs_side_by_side():
    rng = np.random.default_rng(11)
    t_end = 5000
    a = _disc(rng, 100.0, 80.0, 15.0, 3000, t_end)
    b = _disc(rng, 140.0, 80.0, 15.0, 3000, t_end)
    x, y, t = (np.concatenate(c) for c in zip(a, b))
    o = np.argsort(t, kind="stable")
    x, y, t = x[o], y[o], t[o]
    # modes off-centre, as on a ring-shaped object's rim
    modes = np.array([[96.0, 83.0], [143.0, 78.0]])
    cen, age, half = D.extent_centres(x, y, t, t_end, modes, 20.0, 3.0, -1)
    assert np.allclose(cen, [[100, 80], [140, 80]], atol=0.6)
    # mean age of the events given to each mode: those nearer to it within the radius
    d0 = np.hypot(x - 96.0, y - 83.0)
    d1 = np.hypot(x - 143.0, y - 78.0)
    mine = (d0 <= 20) & (d0 <= d1)
    assert math.isclose(age[0], float(np.mean(t_end - t[mine])), rel_tol=1e-12)


def test_centre_on_predictions_uses_each_prediction_once():
    modes = np.array([[10.0, 10.0], [12.0, 10.0], [50.0, 50.0]])
    preds = np.array([[11.0, 10.0], [np.nan, np.nan], [100.0, 100.0], [49.0, 51.0]])
    D.centre_on_predictions(modes, preds, 5.0)
    # the first prediction takes the nearest mode (a tie goes to the first), the far one none
    assert modes.tolist() == [[11.0, 10.0], [12.0, 10.0], [49.0, 51.0]]


def _midpoint_reference(values, pct=3.0):
    return 0.5 * (np.percentile(values, pct) + np.percentile(values, 100 - pct))


def test_robust_midpoint_drops_a_neighbours_edge_beyond_a_gap():
    rng = np.random.default_rng(2)
    own = rng.integers(100, 155, 600)  # this object: columns 100..154
    tail = rng.integers(167, 175, 120)  # a neighbour's edge after a 12 px empty gap
    values = np.concatenate([own, tail])
    lo = 95
    h = np.bincount(values - lo, minlength=90)
    got = D._robust_midpoint(h, lo, len(values), 3.0)
    assert got == _midpoint_reference(own)
    assert abs(_midpoint_reference(values) - got) > 2  # what the plain extent would have said


def test_robust_midpoint_keeps_an_object_split_in_halves_and_a_sparse_one():
    rng = np.random.default_rng(4)
    halves = np.concatenate([rng.integers(100, 120, 300), rng.integers(132, 152, 300)])  # gap, but no minority
    sparse = rng.choice(np.arange(100, 146, 3), 16)  # few events: gaps of 2 px are their spacing
    for values in (halves, sparse):
        h = np.bincount(values - 90, minlength=80)
        assert D._robust_midpoint(h, 90, len(values), 3.0) == _midpoint_reference(values)


@pytest.mark.parametrize("n_modes", [1, 2, 3])
@pytest.mark.parametrize("chord_axis", [-1, 0])
def test_extent_centres_give_each_event_to_the_nearest_mode_ties_to_the_later(n_modes, chord_axis):
    # one pass per number of modes (1, 2, the general loop): each must count the events as the rule says
    rng = np.random.default_rng(20 + n_modes)
    t_end = 5000
    centres = [(100.0, 80.0), (130.0, 80.0), (115.0, 110.0)][:n_modes]
    parts = [_disc(rng, cx, cy, 12.0, 1500, t_end) for cx, cy in centres]
    # events exactly halfway between the first two modes, and stray ones beyond every radius
    mid = (np.full(40, 115, np.uint16), np.arange(60, 100, dtype=np.uint16), np.arange(4000, 4040, dtype=np.int64))
    far = (np.full(30, 300, np.uint16), np.full(30, 200, np.uint16), np.full(30, 4100, np.int64))
    x, y, t = (np.concatenate(c) for c in zip(*parts, mid, far))
    o = np.argsort(t, kind="stable")
    x, y, t = x[o], y[o], t[o]
    modes = np.array(centres) + [0.0, 0.25]  # the first two modes exactly 15 px either side of x = 115
    radius = 20.0
    _, age, _ = D.extent_centres(x, y, t, t_end, modes, radius, 3.0, chord_axis)
    d = np.hypot(x[:, None] - modes[None, :, 0], y[:, None] - modes[None, :, 1])
    d2 = (x[:, None] - modes[None, :, 0]) ** 2 + (y[:, None] - modes[None, :, 1]) ** 2
    # the nearest within the radius; of equal distances the later mode
    best = n_modes - 1 - np.argmin(d2[:, ::-1], axis=1)
    ok = d2[np.arange(len(x)), best] <= radius**2
    for s in range(n_modes):
        mine = ok & (best == s)
        assert mine.sum() > 1000
        assert age[s] == float(np.sum(t_end - t[mine])) / mine.sum()
    if n_modes >= 2:  # the halfway events nearest to the first two went to the second
        halfway = (x == 115) & (d[:, 0] <= radius) & (d[:, 0] == d[:, 1]) & (d[:, 0] == d.min(axis=1))
        assert halfway.any() and (best[halfway] == 1).all()
