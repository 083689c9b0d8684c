"""Known-answer streams for ``centre="silhouette"``: a lopsided object's centre is its silhouette's centroid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evsort.inspection.events import Events
from evsort.inspection.packets import packetize
from evsort.inspection.stages import StreamContext
from evsort.plugins.tracking import _density as D
from evsort.plugins.tracking.meanshift import MeanShiftTracker

from .conftest import chunks

R = 30.0  # radius of the half disc


def _centroid_v(r):
    """A half disc's centroid from its flat edge (4r/3π: 12.7 px for r = 30; its extent's midpoint is at r/2)."""
    return 4 * r / (3 * math.pi)


def _half_disc_rim(rng, n, angle, r):
    """``n`` points on a half disc's outline (flat edge through the origin, the body on +v), its outward normals,
    rotated by ``angle``; the centroid is at ``(0, _centroid_v(r))`` in the body frame."""
    arc = math.pi * r
    s = rng.uniform(0, arc + 2 * r, n)
    on_arc = s < arc
    phi = s / r
    u = np.where(on_arc, r * np.cos(phi), s - arc - r)
    v = np.where(on_arc, r * np.sin(phi), 0.0)
    nu = np.where(on_arc, np.cos(phi), 0.0)
    nv = np.where(on_arc, np.sin(phi), -1.0)
    c, sn = math.cos(angle), math.sin(angle)
    return c * u - sn * v, sn * u + c * v, c * nu - sn * nv, sn * nu + c * nv


def half_disc_stream(start, velocity, angle, t1_us, radius=R, rate_per_ms=1500, seed=0, width=346, height=260):
    """Events of a half disc moving at ``velocity`` (px/µs) from ``start`` (where its centroid is at t = 0).

    Each outline point fires in proportion to its speed along its normal (edges parallel to the motion stay
    silent), ON where the edge advances and OFF where it recedes, 0.7 px of spatial jitter.
    """
    rng = np.random.default_rng(seed)
    n = int(3 * rate_per_ms * t1_us / 1000)
    du, dv, nx, ny = _half_disc_rim(rng, n, angle, radius)
    speed = math.hypot(*velocity)
    along = (nx * velocity[0] + ny * velocity[1]) / speed
    keep = rng.uniform(0, 1, n) < np.abs(along)
    du, dv, nx, ny, along = du[keep], dv[keep], nx[keep], ny[keep], along[keep]
    t = np.sort(rng.uniform(0, t1_us, du.size))
    c, sn = math.cos(angle), math.sin(angle)
    # the body frame's centroid offset, rotated: the stream's centre path is the centroid's
    ox, oy = -sn * _centroid_v(radius), c * _centroid_v(radius)
    jit = rng.normal(0, 0.7, du.size)
    x = start[0] + velocity[0] * t - ox + du + jit * nx
    y = start[1] + velocity[1] * t - oy + dv + jit * ny
    p = np.where(along > 0, 1, -1).astype(np.int8)
    x, y = np.rint(x), np.rint(y)  # pixel x has its centre at x
    ok = (x >= 0) & (y >= 0) & (x < width) & (y < height)
    return Events(t[ok].astype(np.int64), x[ok].astype(np.uint16), y[ok].astype(np.uint16), p[ok], width, height)


def _mean_error(ev, start, velocity, centre):
    tr = MeanShiftTracker(roi_size=90, min_events=250, confirmations=5, centre=centre)
    tr.setup(StreamContext(346, 260))
    out = []
    for p in packetize(chunks(ev), span_us=500):
        out += tr.process(p)
    out += tr.finish()
    assert len(out) == 1
    trk = np.asarray(out[0].track)
    a, b = out[0].fully_visible_us
    sel = (trk[:, 0] >= a) & (trk[:, 0] <= b)
    t = trk[sel, 0]
    ex = trk[sel, 1] - (start[0] + velocity[0] * t)
    ey = trk[sel, 2] - (start[1] + velocity[1] * t)
    return float(np.hypot(ex, ey).mean())


# (start, velocity px/µs, flat edge's angle): along the belt with the flat edge along it, across it and
# slanted, and falling (motion along y)
CASES = {
    "belt, flat edge along the motion": ((-40.0, 120.0), (4.4e-3, 0.0), 0.0),
    "belt, flat edge across the motion": ((-40.0, 130.0), (4.4e-3, 0.0), math.pi / 2),
    "belt, slanted": ((-40.0, 125.0), (4.4e-3, 0.3e-3), 3.6),
    "falling": ((170.0, -40.0), (0.2e-3, 4.0e-3), 1.0),
}


@pytest.mark.parametrize("name", CASES)
def test_the_silhouette_centre_follows_a_half_discs_centroid(name):
    start, velocity, angle = CASES[name]
    t1 = int((400 if velocity[0] > velocity[1] else 340) / max(velocity))
    ev = half_disc_stream(start, velocity, angle, t1)
    extent = _mean_error(ev, start, velocity, "extent")
    silhouette = _mean_error(ev, start, velocity, "silhouette")
    # the extent's midpoint lies R/2 - 4R/(3π) = 2.27 px from the centroid, towards the flat edge
    assert extent > 1.5
    assert silhouette <= 0.5


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_silhouette_centre_holds_for_random_sizes_speeds_poses_and_directions(seed):
    rng = np.random.default_rng(seed)
    radius = rng.uniform(22.0, 34.0)
    speed = rng.uniform(2.5e-3, 6.0e-3)  # px/µs
    heading = rng.uniform(-0.25, 0.25) + (0.0 if seed != 2 else math.pi / 2)  # along x, or falling along y
    velocity = (speed * math.cos(heading), speed * math.sin(heading))
    start = (-40.0, rng.uniform(100.0, 160.0)) if seed != 2 else (rng.uniform(130.0, 210.0), -40.0)
    angle = rng.uniform(0, 2 * math.pi)
    t1 = int(((400.0 if seed != 2 else 320.0) + 40.0) / speed)
    ev = half_disc_stream(start, velocity, angle, t1, radius=radius, seed=seed)
    extent = _mean_error(ev, start, velocity, "extent")
    silhouette = _mean_error(ev, start, velocity, "silhouette")
    # the extent's midpoint is off by 3.7-4.4 px on these three; the silhouette 0.25-0.58 px (the motion up to
    # 14° off the chord axis and up to 3 px per packet)
    assert silhouette <= 0.8
    assert extent > 2.0


def _band_events(rng, left, right, rows, shift):
    """One packet of an object moving +x by ``shift`` px: per row its trailing (``left``) and leading (``right``)
    edge bands, ``shift`` px wide."""
    xs, ys = [], []
    for r, lo, hi in zip(rows, left, right):
        for edge in (lo, hi):
            k = int(rng.integers(4, 9))
            xs.append(np.rint(edge - rng.uniform(0, shift, k)))
            ys.append(np.full(k, r))
    return np.concatenate(xs).astype(np.uint16), np.concatenate(ys).astype(np.uint16)


def test_extent_centres_give_a_triangles_centroid_from_its_chords():
    # a right triangle, vertices (100, 80), (140, 80), (100, 110) moving +x: its centroid is (113.3, 90), its
    # extent's midpoint (120, 95); a packet's events on its edges, in random order
    rng = np.random.default_rng(3)
    rows = np.arange(80, 111)
    right = 100 + 40 * (1 - (rows - 80) / 30)
    x, y = _band_events(rng, np.full(rows.size, 100.0), right, rows, 2.0)
    o = rng.permutation(x.size)
    x, y = x[o], y[o]
    t = np.sort(rng.integers(4500, 5000, x.size)).astype(np.int64)
    modes = np.array([[118.0, 94.0]])
    ext, _, half_e = D.extent_centres(x, y, t, 5000, modes, 45.0, 1.0, -1)
    sil, _, half_s = D.extent_centres(x, y, t, 5000, modes, 45.0, 1.0, 0)
    assert abs(ext[0, 0] - 119.0) < 1.0 and abs(ext[0, 1] - 95.0) < 1.0
    # the packet's 2 px of motion add a 2 × 31 px strip behind the trailing edge to what its chords cover: the
    # centroid of triangle (area 600) and strip (62) together
    assert abs(sil[0, 0] - (600 * 113.33 + 62 * 99.0) / 662) < 0.5
    assert abs(sil[0, 1] - (600 * 90.0 + 62 * 95.0) / 662) < 0.5
    # the box around the centroid still covers the extent
    assert np.all(sil[0] - half_s[0] <= ext[0] - half_e[0] + 1e-9)
    assert np.all(sil[0] + half_s[0] >= ext[0] + half_e[0] - 1e-9)
