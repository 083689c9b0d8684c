"""Known-answer streams for the crowded-belt settings: discs that enter the view together stay two objects, and
ellipses whose boxes overlap or that touch across the motion keep their identities and centres."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.app.bench.tracking_cli import SCENE_TRACKERS
from evsort.inspection.events import Events, RecordingChunk
from evsort.inspection.packets import packetize
from evsort.inspection.stages import StreamContext
from evsort.plugins.tracking.meanshift import MeanShiftTracker

V = 4.4 / 1000  # px per µs: the conveyor belt


def _track(ev, chunk_events=50_000, **overrides):
    tr = MeanShiftTracker(**dict(SCENE_TRACKERS["crowded"]["tracker"], **overrides))
    tr.setup(StreamContext(346, 260))
    out = []
    reads = (RecordingChunk(ev[i : i + chunk_events]) for i in range(0, len(ev), chunk_events))
    for p in packetize(reads, span_us=500):
        out += tr.process(p)
    return out + tr.finish()


def _errors(objs, paths):
    """Per path: the mean centre error over its fully-visible span of the object that follows it (distinct ones)."""
    got = []
    for _, _, f in paths:
        best = (np.inf, None)
        for o in objs:
            trk = np.asarray(o.track)
            a, b = o.fully_visible_us
            sel = (trk[:, 0] >= a) & (trk[:, 0] <= b)
            tx, ty = f(trk[sel, 0])
            err = float(np.hypot(trk[sel, 1] - tx, trk[sel, 2] - ty).mean())
            best = min(best, (err, o.object_id), key=lambda e: e[0])
        got.append(best)
    return got


PAIRS = {
    # two r = 30 discs one behind the other along the belt, their outlines 2 px apart: the front disc's box
    # held the back disc's leading arc (errors 2.7 and 4.3 px before the side rule)
    "in a row": (30.0, [(-40.0, 130.0), (-102.0, 130.0)], 2.0),
    # two r = 25 discs entering together, offset along and across the belt (2.6 px before)
    "diagonal": (25.0, [(-40.0, 110.0), (-80.0, 150.0)], 1.5),
}


#: The crowded scene's settings (each track's outline shares out the events, the silhouette's centroid is the
#: centre) and the ones before them (boxes, the extent's midpoint; with boxes the silhouette failed "in a row":
#: 2.97 px, a neighbour's arc stretched some of the back disc's chords).
SETTINGS = {"scene": {}, "boxes": {"touching_partition": "box", "centre": "extent"}}


@pytest.mark.parametrize("settings", SETTINGS)
@pytest.mark.parametrize("name", PAIRS)
def test_two_discs_entering_together_are_two_objects_at_their_centres(name, settings, disc_stream):
    radius, starts, limit = PAIRS[name]
    paths = [(0, 100_000, lambda t, x0=x0, y0=y0: (x0 + V * t, y0 + 0 * t)) for x0, y0 in starts]
    objs = _track(disc_stream(paths, radius=radius, rate_per_ms=1200), **SETTINGS[settings])
    errs = _errors(objs, paths)
    assert len(objs) == 2 and len({e[1] for e in errs}) == 2
    assert max(e[0] for e in errs) <= limit


def test_the_crowded_settings_do_not_depend_on_how_the_stream_is_read(disc_stream):
    starts = PAIRS["in a row"][1]
    paths = [(0, 100_000, lambda t, x0=x0, y0=y0: (x0 + V * t, y0 + 0 * t)) for x0, y0 in starts]
    ev = disc_stream(paths, radius=30.0, rate_per_ms=1200)
    a = _track(ev, 50_000)
    b = _track(ev, 7_777)
    assert [o.object_id for o in a] == [o.object_id for o in b]
    for oa, ob in zip(a, b):
        assert np.array_equal(np.asarray(oa.track), np.asarray(ob.track))
        assert oa.fully_visible_us == ob.fully_visible_us


def moving_ellipses(objects, width=346, height=260, rate_per_ms=1200, seed=0):
    """Events on the outlines of ellipses ``(t0, t1, centre(t), (a, b), angle, (vx, vy)[, spin])`` (semi-axes in px,
    the major axis at ``angle`` rad at ``t0``, velocity in px/µs, turning at ``spin`` rad/µs).

    As on a camera, an outline point fires at a rate proportional to the speed of its edge along its normal (the
    flanks parallel to the motion stay silent), ON where the edge leads, OFF where it trails.
    """
    rng = np.random.default_rng(seed)
    ts, xs, ys, ps = [], [], [], []
    for t0, t1, f, (a, b), angle, (vx, vy), *spin in objects:
        n = int(4 * rate_per_ms * (t1 - t0) / 1000)
        phi = rng.uniform(0, 2 * np.pi, n)
        ca, sa = np.cos(angle), np.sin(angle)
        # outward normal and arc length of the outline at phi (in the ellipse's own axes, then rotated)
        ux, uy = np.cos(phi) / a, np.sin(phi) / b
        norm = np.hypot(ux, uy)
        nx, ny = (ca * ux - sa * uy) / norm, (sa * ux + ca * uy) / norm
        along = (nx * vx + ny * vy) / np.hypot(vx, vy)
        weight = np.abs(along) * np.hypot(a * np.sin(phi), b * np.cos(phi))
        keep = rng.uniform(0, weight.max(), n) < weight
        keep &= np.cumsum(keep) <= rate_per_ms * (t1 - t0) / 1000
        phi, along, nx, ny = phi[keep], along[keep], nx[keep], ny[keep]
        ux, uy, norm = ux[keep], uy[keep], norm[keep]
        t = np.sort(rng.uniform(t0, t1, phi.size))
        cx, cy = f(t)
        if spin:
            # turning at spin[0] rad/µs; which edge fires, and as what, is taken at the start pose (beans turn a
            # few degrees while in view)
            ca, sa = np.cos(angle + spin[0] * (t - t0)), np.sin(angle + spin[0] * (t - t0))
            nx, ny = (ca * ux - sa * uy) / norm, (sa * ux + ca * uy) / norm
        ex, ey = a * np.cos(phi), b * np.sin(phi)
        jitter = rng.normal(0, 0.7, phi.size)
        ts.append(t)
        xs.append(cx + ca * ex - sa * ey + jitter * nx)
        ys.append(cy + sa * ex + ca * ey + jitter * ny)
        ps.append(np.where(along > 0, 1, -1))
    t, x, y, p = (np.concatenate(v) for v in (ts, xs, ys, ps))
    keep = (x >= 0) & (y >= 0) & (x < width) & (y < height)
    o = np.argsort(t[keep], kind="stable")
    t, x, y, p = (v[keep][o] for v in (t, x, y, p))
    return Events(t.astype(np.int64), x.astype(np.uint16), y.astype(np.uint16), p.astype(np.int8), width, height)


def _ellipse_gap(c1, ax1, ang1, c2, ax2, ang2, n=720):
    """Smallest distance between two ellipse outlines (centres, semi-axes, angles), sampled."""
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)

    def pts(c, ax, ang):
        ex, ey = ax[0] * np.cos(phi), ax[1] * np.sin(phi)
        return np.stack([c[0] + np.cos(ang) * ex - np.sin(ang) * ey, c[1] + np.sin(ang) * ex + np.cos(ang) * ey], 1)

    p, q = pts(c1, ax1, ang1), pts(c2, ax2, ang2)
    return float(np.sqrt(((p[:, None] - q[None]) ** 2).sum(-1)).min())


def apart(axes, angles, direction, gap, shifts=(0.0,)):
    """How far (px) the second of two ellipses (half axes ``axes``, angles ``angles``) lies from the first along
    the unit vector ``direction`` when their outlines come within ``gap`` px of each other at the closest of the
    further ``shifts`` (offset vectors) — found by bisection."""
    lo, hi = 0.0, 80.0
    for _ in range(25):
        d = 0.5 * (lo + hi)
        closest = min(_ellipse_gap((0, 0), axes[0], angles[0], d * direction + s, axes[1], angles[1]) for s in shifts)
        lo, hi = (d, hi) if closest < gap else (lo, d)
    return hi


def _passing_pair(rng):
    """Two beans (random size, pose, heading within 35° of +x, speed 3-6 px/ms) side by side across their motion,
    the second 15-25 % faster, so that it draws level with the first in the middle of the view and passes it;
    their boxes overlap, and their outlines come within 2-5 px of each other (never closer)."""
    heading = rng.uniform(-0.6, 0.6)
    speed = rng.uniform(3.0, 6.0) / 1000
    axes = [(rng.uniform(24, 32), rng.uniform(13, 17)) for _ in range(2)]
    angles = rng.uniform(0, np.pi, 2) + heading
    u = np.array([np.cos(heading), np.sin(heading)])
    w = np.array([-u[1], u[0]])
    hi = apart(axes, angles, w, rng.uniform(2.0, 5.0), [s * u for s in range(-60, 61, 6)])
    duration = 420.0 / speed
    mid = np.array([173.0, 130.0])
    objs = []
    for i, (v, side) in enumerate(((u * speed, -0.5 * hi), (u * speed * rng.uniform(1.15, 1.25), 0.5 * hi))):
        start = mid - 0.5 * duration * v + side * w

        def f(t, start=start, v=v):
            return start[0] + v[0] * t, start[1] + v[1] * t

        objs.append((0.0, duration, f, axes[i], angles[i], tuple(v)))
    return objs


def _path_errors(objs, tracked):
    """Per ellipse: (mean centre error over the fully-visible span of the tracked object that follows it, its
    object id)."""
    paths = [(t0, t1, f) for t0, t1, f, *_ in objs]
    return _errors(tracked, paths)


def _assert_both_kept(objs, seed, limit=1.5):
    """Tracked at the crowded scene's settings, the two ellipses are two objects, each followed by its own, whose
    mean centre error over its fully-visible span is at most ``limit`` px."""
    tracked = _track(moving_ellipses(objs, seed=seed))
    errs = _path_errors(objs, tracked)
    assert len(tracked) == 2 and len({e[1] for e in errs}) == 2
    assert max(e[0] for e in errs) <= limit


@pytest.mark.parametrize("trial", range(3))
def test_beans_passing_side_by_side_keep_their_identities_and_centres(trial):
    _assert_both_kept(_passing_pair(np.random.default_rng(100 + trial)), trial)


def _across_pair(rng):
    """A bean lying across its motion (random size, heading within 35° of +x, tilt within 20° of across, speed 3-6
    px/ms) and a second bean of random pose beside it across the motion, both on one belt, their outlines 1-3 px
    apart: the contact's normal runs across the motion, so it gives almost no events of its own."""
    heading = rng.uniform(-0.6, 0.6)
    speed = rng.uniform(3.0, 6.0) / 1000
    axes = [(rng.uniform(26, 32), rng.uniform(13, 16)), (rng.uniform(22, 32), rng.uniform(13, 17))]
    angles = np.array([heading + 0.5 * np.pi + rng.uniform(-0.35, 0.35), heading + rng.uniform(0, np.pi)])
    u = np.array([np.cos(heading), np.sin(heading)])
    w = np.array([-u[1], u[0]])
    hi = apart(axes, angles, w, rng.uniform(1.0, 3.0))
    duration = 420.0 / speed
    v = u * speed
    objs = []
    for i, side in enumerate((-0.5 * hi, 0.5 * hi)):
        start = np.array([173.0, 130.0]) - 0.5 * duration * v + side * w

        def f(t, start=start):
            return start[0] + v[0] * t, start[1] + v[1] * t

        objs.append((0.0, duration, f, axes[i], angles[i], tuple(v)))
    return objs


@pytest.mark.parametrize("trial", range(3))
def test_a_bean_across_the_motion_touching_one_beside_it_keeps_its_centre(trial):
    _assert_both_kept(_across_pair(np.random.default_rng(200 + trial)), trial)


#: Fastest turn of the hand-made beans (rad/µs): 15°/s, a few degrees while in view (the simulator's beans turn
#: up to ~30°/s).
SPIN = np.radians(15.0) / 1e6


def _min_gap(objs, times):
    """Smallest distance between the two ellipses' outlines at ``times`` (µs)."""
    (_, _, f1, ax1, an1, _, s1), (_, _, f2, ax2, an2, _, s2) = objs
    return min(_ellipse_gap(f1(t), ax1, an1 + s1 * t, f2(t), ax2, an2 + s2 * t) for t in times)


def _belt_pair(rng, offset):
    """Two beans on one belt (random heading within 35° of +x, speed 3-6 px/ms, sizes, turning up to :data:`SPIN`):
    their poses and where the second lies from the first come from ``offset(rng, u, w, axes)`` -> (the first's angle,
    the second's, the second's centre from the first's), with ``u`` the unit heading and ``w`` across it."""
    heading = rng.uniform(-0.6, 0.6)
    speed = rng.uniform(3.0, 6.0) / 1000
    axes = [(rng.uniform(24, 32), rng.uniform(13, 17)) for _ in range(2)]
    u = np.array([np.cos(heading), np.sin(heading)])
    w = np.array([-u[1], u[0]])
    first, second, shift = offset(rng, u, w, axes)
    spins = rng.uniform(-SPIN, SPIN, 2)
    duration = 420.0 / speed
    v = u * speed
    start = np.array([173.0, 130.0]) - 0.5 * duration * v - 0.5 * shift
    objs = []
    for i, (c0, angle) in enumerate(((start, first), (start + shift, second))):

        def f(t, c0=c0):
            return c0[0] + v[0] * t, c0[1] + v[1] * t

        objs.append((0.0, duration, f, axes[i], angle, tuple(v), spins[i]))
    return objs


def _behind(rng, u, w, axes):
    """Two beans of random pose, the second right behind the first along the belt, their outlines 2.5-4 px apart."""
    first, second = rng.uniform(0, np.pi, 2)
    return first, second, apart(axes, (first, second), -u, rng.uniform(2.5, 4.0)) * -u


@pytest.mark.parametrize("trial", range(3))
def test_a_bean_entering_right_behind_another_is_its_own_object(trial):
    # the two together fit object_px while the one behind is cut by the sensor's edge, and its leading arc touched
    # the trailing arc of the one in front: it was one cluster, measured as the front bean (crowded seed 1 beans 6,
    # 12: 8 px off at the start of their span)
    objs = _belt_pair(np.random.default_rng(300 + trial), _behind)
    assert _min_gap(objs, np.linspace(0, objs[0][1], 9)) > 0.5
    _assert_both_kept(objs, trial)


def _end_beside(rng, u, w, axes):
    """The first bean lying along the belt (within 17°), the second across it (within 17°) beside it, shifted back
    along the belt by 55-85 % of the first's half length: the second's end comes within 1.5-3 px of the first's
    rear, where both beans' trailing arcs run into each other."""
    heading = np.arctan2(u[1], u[0])
    first = heading + rng.uniform(-0.3, 0.3)
    second = heading + 0.5 * np.pi + rng.uniform(-0.3, 0.3)
    back = -rng.uniform(0.55, 0.85) * axes[0][0] * u
    side = apart(axes, (first, second), w, rng.uniform(1.5, 3.0), [back])
    return first, second, back + side * w


@pytest.mark.parametrize("trial", range(3))
def test_a_bean_whose_end_touches_the_rear_of_another_keeps_both_centres(trial):
    # the trailing arcs of both made one component, which went whole to the bean across the belt: the other was
    # followed half its length ahead (crowded seed 2 bean 8, 11 px)
    objs = _belt_pair(np.random.default_rng(400 + trial), _end_beside)
    assert _min_gap(objs, np.linspace(0, objs[0][1], 9)) > 0.5
    _assert_both_kept(objs, trial)
