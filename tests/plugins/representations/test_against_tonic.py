"""The representations tonic also has give tonic's numbers, or a documented, asserted difference.

tonic (GPL, the ``bench`` extra) is only a reference here; the product never imports it.
tonic computes HATS in float32, so the streams keep ``t`` below 2^24 µs (exact in float32).
"""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.events import Events
from evsort.plugins import representations as R

from .conftest import random_events

tonic_fn = pytest.importorskip("tonic.functional")


def _tonic(ev: Events, xy_dtype="<i2", p_dtype="<i1") -> np.ndarray:
    a = np.zeros(len(ev), dtype=[("x", xy_dtype), ("y", xy_dtype), ("t", "<i8"), ("p", p_dtype)])
    a["x"], a["y"], a["t"] = ev.x, ev.y, ev.t
    a["p"] = ev.p > 0
    return a


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize(
    "cell,rho,memory,tau", [(3, 1, 800, 300.0), (3, 1, 10_000, 1000.0), (5, 2, 500, 150.0), (4, 1, 2000, 50.0)]
)
def test_hats_exp_equals_tonic(seed, cell, rho, memory, tau):
    ev = random_events(500, width=13, height=10, span_us=6000, seed=seed)
    ref = tonic_fn.to_averaged_timesurface_numpy(_tonic(ev), (13, 10, 2), cell, 2 * rho + 1, memory, tau, "exp")
    got = R.hats(ev, cell_size=cell, rho=rho, tau_us=tau, memory_us=memory, decay="exp")
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, atol=1e-6, rtol=1e-6)


def test_hats_linear_equals_tonic_without_the_clamp_and_the_clamp_is_a_documented_difference():
    ev = random_events(600, width=12, height=9, span_us=6000, seed=5)
    tau, memory = 200.0, 3000  # memory reaches beyond 3 tau, where tonic's linear surface goes negative
    ref = tonic_fn.to_averaged_timesurface_numpy(_tonic(ev), (12, 9, 2), 3, 3, memory, tau, "lin")
    unclamped = R.hats(ev, tau_us=tau, memory_us=memory, decay="lin", clamp=False)
    np.testing.assert_allclose(unclamped, ref, atol=1e-6, rtol=1e-6)
    assert ref.min() < 0  # tonic: old events subtract from the histogram
    clamped = R.hats(ev, tau_us=tau, memory_us=memory, decay="lin")
    assert clamped.min() >= 0 and np.abs(clamped - ref).max() > 0.1


def test_tonic_hats_on_unsigned_coordinates_wraps_and_ours_does_not():
    ev = random_events(500, width=12, height=9, seed=7)
    signed = tonic_fn.to_averaged_timesurface_numpy(_tonic(ev), (12, 9, 2), 3, 3, 1000, 300.0, "exp")
    unsigned = tonic_fn.to_averaged_timesurface_numpy(_tonic(ev, xy_dtype="<u2"), (12, 9, 2), 3, 3, 1000, 300.0, "exp")
    ours = R.hats(ev, tau_us=300.0, memory_us=1000)  # Events hold uint16 columns; the kernel works in int64
    np.testing.assert_allclose(ours, signed, atol=1e-6)
    # with uint16 columns tonic's x_j - x_i wraps for neighbours left of / above the event: they vanish
    assert np.abs(unsigned - signed).max() > 0.05
    assert np.all(unsigned[:, :, 0, :] == 0) and np.all(unsigned[:, :, :, 0] == 0)


@pytest.mark.parametrize("seed", range(3))
def test_voxel_grid_tonic_convention_equals_tonic(seed):
    ev = random_events(800, width=10, height=7, seed=seed)
    ref = tonic_fn.to_voxel_grid_numpy(_tonic(ev), (10, 7, 2), 6)
    got = R.voxel_grid(ev, n_bins=6, convention="tonic")
    assert ref.shape == (6, 1, 7, 10)
    np.testing.assert_allclose(got, ref[:, 0], atol=1e-6)


def test_voxel_grid_differences_from_tonic():
    ev = random_events(800, width=10, height=7, seed=11)
    # tonic scales time by n_bins: an event in the last bin loses the share that would go to bin n_bins, and
    # the last event (tau = n_bins) is dropped whole; rpg_e2vid (our default) scales by n_bins - 1 and keeps
    # every event's whole polarity
    tonic = tonic_fn.to_voxel_grid_numpy(_tonic(ev), (10, 7, 2), 6)[:, 0]
    e2vid = R.voxel_grid(ev, n_bins=6)
    pol = ev.p.astype(float)
    assert e2vid.sum() == pytest.approx(pol.sum(), abs=1e-3)
    tau = 6 * (ev.t - ev.t[0]) / (ev.t[-1] - ev.t[0])
    kept = np.where(tau < 5, 1.0, np.clip(6 - tau, 0, 1))  # 1 - (tau - 5) in the last bin, 0 at tau = 6
    assert tonic.sum() == pytest.approx((pol * kept).sum(), abs=1e-3)
    assert abs(tonic.sum() - e2vid.sum()) > 0.5
    # tonic on a boolean polarity column: pols[pols == 0] = -1 sets False to True, so every event counts ON
    b = _tonic(ev, p_dtype="?")
    tonic_bool = tonic_fn.to_voxel_grid_numpy(b, (10, 7, 2), 6)[:, 0]
    all_on = R.voxel_grid(Events(ev.t, ev.x, ev.y, np.ones(len(ev)), 10, 7), n_bins=6, convention="tonic")
    np.testing.assert_allclose(tonic_bool, all_on, atol=1e-6)
    assert np.abs(tonic_bool - tonic).max() > 0.5


def test_time_surface_equals_tonic_for_one_slice():
    ev = random_events(700, width=10, height=7, span_us=4000, seed=3)
    ev = ev.time_slice(0, 4000)
    dt = 4000
    ref = tonic_fn.to_timesurface_numpy(_tonic(ev), (10, 7, 2), dt=dt, tau=500.0)
    got = R.time_surface(ev, tau_us=500.0, t_ref=int(ev.t[0]) + dt)  # tonic reads out at the slice's end
    assert ref.shape[0] == 1
    np.testing.assert_allclose(got, ref[0], atol=1e-6)


def test_histogram_equals_tonic_to_frame():
    ev = random_events(700, width=10, height=7, seed=4)
    ref = tonic_fn.to_frame_numpy(_tonic(ev), (10, 7, 2), n_time_bins=1)
    # tonic's time bins are half-open over [first, last): the events at the last timestamp fall out
    np.testing.assert_array_equal(R.histogram(ev.time_slice(None, int(ev.t[-1]))), ref[0])
    assert R.histogram(ev).sum() == len(ev) > ref.sum()
