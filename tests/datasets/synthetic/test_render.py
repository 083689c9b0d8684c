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


def _great_circle_ball(n_rings: int, pole=(0.0, 0.0, 1.0)) -> np.ndarray:
    """A still ball whose ``n_rings`` great circles pass through ``pole`` (body = camera frame), evenly spaced."""
    from evsort.datasets.synthetic.scenes import _meridian_axes

    row = _ball_facing_rings(0).copy()
    row[R.P_NRINGS] = n_rings
    row[R.P_RING_GREAT] = 1.0
    row[R.P_RW0:R.P_RW0 + 3] = 0.12
    row[R.P_RC0:R.P_RC0 + 3] = 0.0
    pole = np.asarray(pole, float)
    for k, a in enumerate(_meridian_axes(np.random.default_rng(0), pole, n_rings, 0.0)):
        row[R.P_RING_AXES + 3 * k:R.P_RING_AXES + 3 * k + 3] = a
    return row


def _dark_runs_on_circle(img: np.ndarray, radius: float) -> int:
    """Dark runs met going once round a circle about the image centre (a run through angle 0 counts once)."""
    c = (img.shape[0] - 1) / 2
    ang = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    prof = img[np.round(c + radius * np.sin(ang)).astype(int), np.round(c + radius * np.cos(ang)).astype(int)]
    dark = prof < 0.6 * np.median(prof)
    return int(np.count_nonzero(dark & ~np.roll(dark, 1)))


@pytest.mark.parametrize("n", [1, 2, 3])
def test_great_circles_facing_their_pole_are_spokes(n):
    """Great circles through a pole that faces the camera cross the disc as n diameters: 2n dark runs on a circle
    round the centre, evenly spaced."""
    row = _great_circle_ball(n)
    img = R.render_object_image(row, row[R.P_T0], 60, background=0.0).astype(float)
    assert _dark_runs_on_circle(img, 12.0) == 2 * n
    # the pole itself (disc centre) lies on every ring: dark
    assert img[30, 30] < 0.6 * img[20:41, 20:41].max()


def test_a_great_circle_hides_at_the_limb():
    """One great circle whose axis faces the camera runs along the limb: the disc's inside shows no ring, while
    the same ring turned side-on crosses it."""
    row = _great_circle_ball(1, pole=(1.0, 0.0, 0.0))
    row[R.P_RING_AXES:R.P_RING_AXES + 3] = (0.0, 0.0, 1.0)
    face_on = R.render_object_image(row, row[R.P_T0], 60, background=0.0).astype(float)
    assert _dark_runs_on_circle(face_on, 12.0) == 0
    row[R.P_RING_AXES:R.P_RING_AXES + 3] = (1.0, 0.0, 0.0)
    side_on = R.render_object_image(row, row[R.P_T0], 60, background=0.0).astype(float)
    assert _dark_runs_on_circle(side_on, 12.0) == 2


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
    tex = R.make_belt_texture(
        np.random.default_rng(0), 50, 512, level=0.05, contrast=0.04, specks_per_kpx=1.0, speck_contrast=0.5
    )
    assert tex.shape == (50, 512) and tex.dtype == np.float32
    log = np.log(tex)
    assert abs(np.median(log) - np.log(0.05)) < 0.02
    assert 0.03 < np.std(log) < 0.12
    # the belt wraps round: sampling at x and x + period gives the same intensity
    base = R.belt_base(tex, 10.25)
    assert R.belt_pixel(tex, 3, 5.0, base) == pytest.approx(
        R.belt_pixel(tex, 3, 5.0, R.belt_base(tex, 10.25 + 512)), rel=1e-6
    )


def _strong_runs(h: np.ndarray, min_area: float) -> list[int]:
    """Signs of the runs of one polarity in ``h`` (zeros end a run) that hold at least ``min_area`` events and
    a quarter of the largest run's."""
    runs, sign, area = [], 0, 0.0
    for v in list(h) + [0.0]:
        s = int(np.sign(v))
        if s != sign:
            if sign:
                runs.append((sign, area))
            sign, area = s, 0.0
        area += abs(v)
    top = max((a for _, a in runs), default=0.0)
    return [s for s, a in runs if a >= max(min_area, 0.25 * top)]


@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_ring_count_recoverable_from_the_events(n):
    """Events of a 3 ms window when the rings face the camera: each ring is a pair of moving edges of opposite
    polarity."""
    from evsort.datasets.synthetic import SimulatedRecording

    plan = SCENES["freefall"].plan(
        1,
        seed=1,
        labels=[f"rings_{n}"],
        ring_halfwidth=0.13,
        ring_spacing=0.55,
        grain_amp=0.0,
        spin_hz=10.0,
        light_tilt_deg=0.0,
        noise_hz=0.0,
        hot_pixels=0,
        frames=False,
        jitter_us=0.0,
    )
    obj = plan.objects[0]
    row = obj.row
    a, b = obj.truth["t_fully_visible_us"]
    t_face = (a + b) / 2
    # ring axis along image x at t_face, spinning about image y: the rings are bands that sweep along x
    row[R.P_RAX:R.P_RAZ + 1] = (1.0, 0.0, 0.0)
    row[R.P_KX:R.P_KZ + 1] = (0.0, 1.0, 0.0)
    row[R.P_PHASE] = -row[R.P_OMEGA] * (t_face - row[R.P_T0]) * 1e-6
    # a straight fall: the shading's gradient along x then makes no events in the strip below
    row[R.P_X0] = 173.0
    row[R.P_VX] = 0.0
    ev = SimulatedRecording(plan).read_all().events.time_slice(int(t_face) - 1500, int(t_face) + 1500)
    # motion-compensate (centre from the edited motion), keep a strip through the centre along the ring axis
    cx, cy = R.object_centres(row, ev.t)
    dx = ev.x - cx
    dy = ev.y - cy
    r = row[R.P_RADIUS]
    m = (np.abs(dy) < 6) & (np.abs(dx) < 0.75 * r)
    profile, _ = np.histogram(dx[m], bins=np.arange(-0.75 * r, 0.75 * r + 1.0, 1.0), weights=ev.p[m])
    profile = np.convolve(profile, np.ones(3), "same")  # a pixel without an event does not split an edge
    profile[np.abs(profile) < 18] = 0  # stray events of the shading moving down are not edges
    runs = _strong_runs(profile, min_area=40)
    assert len(runs) == 2 * n
    assert all(p != q for p, q in zip(runs, runs[1:]))  # alternating: dark band = OFF edge then ON edge
