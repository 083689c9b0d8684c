"""Renderers: the ball's rings, the bean's texture, the belt."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.datasets.synthetic import SCENES
from evsort.datasets.synthetic import render as R


def _ball_facing_rings(n_rings: int) -> np.ndarray:
    """A ball of the plan whose ring axis lies along image x, not spinning: the rings show as vertical bands."""
    plan = SCENES["freefall"].plan(4, seed=1, labels=[f"rings_{n_rings}"], ring_halfwidth=0.13, ring_spacing=0.55)
    row = plan.objects[0].row.copy()
    row[R.P_OMEGA] = 0.0
    row[R.P_PHASE] = 0.0  # body frame = camera frame
    row[R.P_RAX:R.P_RAZ + 1] = (1.0, 0.0, 0.0)
    row[R.P_GRAIN_AMP] = 0.0
    row[R.P_LX:R.P_LZ + 1] = (0.0, 0.0, 1.0)
    row[R.P_RADIUS] = 20.0
    return row


def _dark_bands(profile: np.ndarray) -> int:
    dark = profile < 0.6 * np.median(profile)
    return int(np.count_nonzero(dark[1:] & ~dark[:-1]) + dark[0])


@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_ball_shows_its_number_of_rings(n):
    row = _ball_facing_rings(n)
    img = R.render_object_image(row, row[R.P_T0], 60, background=0.0)
    # a line through the centre along the ring axis, inside the disc
    profile = img[30, 14:47].astype(float)
    assert _dark_bands(profile) == n
    # the disc itself: bright inside, background outside
    assert profile.max() > 0.2 and img[0, 0] == 0.0


def test_spinning_ball_shows_the_rings_only_sometimes():
    # a spin axis along the ring axis keeps the rings edge-on ... one across it turns them away
    row = _ball_facing_rings(3)
    row[R.P_KX:R.P_KZ + 1] = (0.0, 1.0, 0.0)
    row[R.P_OMEGA] = 2 * np.pi * 20.0
    counts = []
    for k in range(10):
        t = row[R.P_T0] + k * 2500.0  # a quarter turn every 12.5 ms
        img = R.render_object_image(row, t, 60, background=0.0)
        counts.append(_dark_bands(img[30, 14:47].astype(float)))
    assert max(counts) == 3
    assert min(counts) < 3


def test_bean_sprites_borlotti_are_patterned_white_plain():
    rng = np.random.default_rng(0)
    kw = dict(length_px=60, width_px=38, albedo=0.8, pattern_albedo=0.25, light=(0.0, 0.0, 1.0), ambient=0.6)
    wi, wa = R.make_bean_sprite(rng, "white", **kw)
    bi, ba = R.make_bean_sprite(rng, "borlotti", **kw)
    for i, a in ((wi, wa), (bi, ba)):
        assert i.shape == a.shape and a.max() == pytest.approx(1.0) and a.min() == 0.0
        inside = a > 0.99
        assert 0.6 * np.pi * 60 * 38 < inside.sum() / R.BEAN_OVERSAMPLE**2 * 4 < 1.3 * np.pi * 60 * 38
    def spread(i, a):
        core = a > 0.99
        v = i[core] / a[core]
        return np.percentile(v, 95) - np.percentile(v, 5), np.mean(v < 0.45)
    w_spread, w_dark = spread(wi, wa)
    b_spread, b_dark = spread(bi, ba)
    assert b_dark > 0.03 and w_dark < 0.01  # dark dots and streaks only on Borlotti
    assert b_spread > w_spread


def test_belt_texture_is_faint_and_periodic():
    tex = R.make_belt_texture(np.random.default_rng(0), 50, 512, level=0.05, contrast=0.04, specks_per_kpx=1.0, speck_contrast=0.5)
    assert tex.shape == (50, 512) and tex.dtype == np.float32
    log = np.log(tex)
    assert abs(np.median(log) - np.log(0.05)) < 0.02
    assert 0.03 < np.std(log) < 0.12
    # the belt wraps round: sampling at x and x + period gives the same intensity
    base = R.belt_base(tex, 10.25)
    assert R.belt_pixel(tex, 3, 5.0, base) == pytest.approx(R.belt_pixel(tex, 3, 5.0, R.belt_base(tex, 10.25 + 512)), rel=1e-6)
