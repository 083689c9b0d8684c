"""The contrast curve built as events arrive (plugins/windows/incremental.py) equals the whole span's curve."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.events import Events
from evsort.plugins.windows import contrast_curve
from evsort.plugins.windows.incremental import ContrastCurve, CurveBuilder

from .test_cbw import _clustered


@pytest.mark.parametrize("seed", range(10))
def test_curve_built_over_random_packet_cuts_equals_the_whole_curve_bit_for_bit(seed):
    rng = np.random.default_rng(700 + seed)
    size = int(rng.choice([8, 30, 60]))
    ev = _clustered(rng, int(rng.integers(200, 6000)), size, 40_000)
    window, step, rho = int(rng.integers(100, 3000)), int(rng.integers(1, 200)), int(rng.integers(0, 3))
    a = int(rng.integers(0, 5000))
    b = int(rng.integers(a + 1, 42_000))
    _, want = contrast_curve(ev, (a, b), window_us=window, rho=rho, step_us=step)
    builder = CurveBuilder(size, window, rho, step)
    cuts = np.sort(rng.integers(0, 45_000, int(rng.integers(1, 40))))
    for cut in cuts:  # the events known at each cut: those before it, as a tracker would have placed them
        k = int(np.searchsorted(ev.t, cut))
        builder.extend(ev.t[:k], ev.x[:k], ev.y[:k], ev.p[:k], a, int(cut))
    got = builder.curve(ev.t, ev.x, ev.y, ev.p, (a, b))
    assert got.counts.dtype == np.int64 and np.array_equal(got.counts, want)
    assert (got.origin_us, got.window_us, got.rho, got.step_us) == (a, window, rho, step)


def test_windows_are_counted_only_once_complete_and_a_new_origin_starts_again():
    ev = Events([0, 100, 2000, 2100], [1, 2, 1, 2], [1, 2, 1, 2], [1, -1, 1, -1], 8, 8)
    builder = CurveBuilder(8, 200, 1, 100)
    builder.extend(ev.t[:2], ev.x[:2], ev.y[:2], ev.p[:2], 0, 250)  # only [0, 200) has all its events
    assert builder.done == 0  # fewer new positions than a window length: left for later
    builder.compute_to(ev.t[:2], ev.x[:2], ev.y[:2], ev.p[:2], 1)
    assert builder.done == 1 and builder.counts[0] == 2
    builder.extend(ev.t, ev.x, ev.y, ev.p, 0, 2150)  # windows ending by 2150: starts 0 … 1900
    assert builder.done == 20 and builder.counts[:20].tolist() == [2] + [0] * 19  # [1900, 2100) holds one event
    builder.extend(ev.t, ev.x, ev.y, ev.p, 100, 2150)  # the span starts elsewhere: counted again from there
    assert builder.origin_us == 100 and builder.done == 19 and builder.counts[0] == 0
    builder.extend(ev.t, ev.x, ev.y, ev.p, None, 9000)
    assert builder.done == 0
    curve = builder.curve(ev.t, ev.x, ev.y, ev.p, (1900, 2300))  # a curve for another span is counted whole
    assert curve.origin_us == 1900 and curve.counts.tolist() == [0, 2, 0]


def test_a_curve_answers_only_for_its_own_span_and_parameters():
    c = ContrastCurve(1000, 500, 1, 50, np.arange(30, dtype=np.int64))
    assert c.positions_for((1000, 2000), 500, 1, 50).tolist() == list(range(11))  # (2000-1000-500)//50 + 1
    assert c.positions_for((1000, 1100), 500, 1, 50).tolist() == [0]  # shorter than a window: one position
    assert c.positions_for((1050, 2000), 500, 1, 50) is None
    assert c.positions_for((1000, 2000), 400, 1, 50) is None
    assert c.positions_for((1000, 2000), 500, 2, 50) is None
    assert c.positions_for((1000, 2000), 500, 1, 25) is None
    assert c.positions_for((1000, 9000), 500, 1, 50) is None  # the curve is too short for this span
