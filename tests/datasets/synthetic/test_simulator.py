"""The simulator end to end: determinism, streaming, ground truth against the events, frames."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.datasets.synthetic import SCENES, simulate
from evsort.inspection.errors import ConfigError

TRUTH_KEYS = {"scene", "sensor", "duration_us", "hot_pixels", "objects", "params", "seed"}
OBJECT_KEYS = {"id", "label", "t_in_view_us", "t_fully_visible_us", "track", "motion"}


@pytest.mark.parametrize("scene", ["freefall", "conveyor"])
def test_same_seed_same_events_other_seed_other_events(scene):
    kw = dict(objects=1, frames=False, tail_us=2000, lead_in_us=2000)
    a = simulate(scene, seed=5, **kw).read_all().events
    b = simulate(scene, seed=5, **kw).read_all().events
    c = simulate(scene, seed=6, **kw).read_all().events
    assert len(a) > 1000
    assert a == b
    assert a != c


def test_replaying_a_recording_gives_the_same_chunks(freefall_clean):
    rec, whole = freefall_clean
    again = rec.read_all()
    assert again.events == whole.events
    np.testing.assert_array_equal(again.frames.images, whole.frames.images)


@pytest.mark.parametrize("fixture", ["freefall_clean", "conveyor_clean"])
def test_chunks_are_sorted_bounded_and_inside_the_sensor(fixture, request):
    rec, _ = request.getfixturevalue(fixture)
    last = -1
    n = 0
    for chunk in rec.chunks():
        ev = chunk.events
        assert ev.sensor_size == (rec.width, rec.height)
        assert ev.first_problem(last) is None  # sorted, inside the sensor, polarity ±1
        assert len(ev) < 1 << 20
        if len(ev):
            last = int(ev.t[-1])
        n += len(ev)
    assert last <= rec.duration_us
    assert n > 10_000


@pytest.mark.parametrize("fixture", ["freefall_clean", "conveyor_clean"])
def test_truth_schema(fixture, request):
    rec, _ = request.getfixturevalue(fixture)
    t = rec.truth
    assert TRUTH_KEYS <= set(t)
    assert t["sensor"] == [346, 260] and t["scene"] in SCENES
    assert t["hot_pixels"] == []
    assert len(t["objects"]) == 4
    for o in t["objects"]:
        assert OBJECT_KEYS <= set(o)
        assert o["label"] in SCENES[t["scene"]].labels
        a, b = o["t_in_view_us"]
        fa, fb = o["t_fully_visible_us"]
        assert 0 < a < fa < fb < b <= t["duration_us"]
        tr = np.array(o["track"])
        assert tr.shape[1] == 3
        assert np.all(np.diff(tr[:, 0]) == 1000)  # every millisecond
        assert tr[0, 0] >= a and tr[-1, 0] <= b
        # the motion model reproduces the track: centre = p0 + v0·τ + a·τ²/2
        m = o["motion"]
        tau = (tr[:, 0] - m["t0_us"]) * 1e-6
        for k in (0, 1):
            np.testing.assert_allclose(
                tr[:, 1 + k], m["p0_px"][k] + m["v0_px_s"][k] * tau + 0.5 * m["a_px_s2"][k] * tau**2, atol=2e-3
            )
    # balanced labels: the four balls are one of each class, the beans two of each
    labels = sorted(o["label"] for o in t["objects"])
    assert labels == sorted(SCENES[t["scene"]].labels * (4 // len(SCENES[t["scene"]].labels)))


@pytest.mark.parametrize("fixture", ["freefall_clean", "conveyor_clean"])
def test_event_centroid_follows_the_truth_track(fixture, request):
    rec, whole = request.getfixturevalue(fixture)
    ev = whole.events
    half = SCENES[rec.truth["scene"]].roi_size / 2
    errs = []
    for o in rec.truth["objects"]:
        fa, fb = o["t_fully_visible_us"]
        tr = np.array(o["track"], dtype=float)
        others = [p for p in rec.truth["objects"] if p is not o]
        for t0 in range(fa, fb - 1000, 1000):
            # windows in which no other object is in view (beans may share the view)
            if any(p["t_in_view_us"][0] < t0 + 1000 and p["t_in_view_us"][1] > t0 for p in others):
                continue
            w = ev.time_slice(t0, t0 + 1000)
            cx = np.interp(t0 + 500, tr[:, 0], tr[:, 1])
            cy = np.interp(t0 + 500, tr[:, 0], tr[:, 2])
            # the ROI around the truth: the belt's events elsewhere would pull the centroid to the belt's middle
            m = (np.abs(w.x - cx) < half) & (np.abs(w.y - cy) < half)
            if m.sum() < 100:
                continue
            errs.append(np.hypot(w.x[m].mean() - cx, w.y[m].mean() - cy))
    errs = np.array(errs)
    assert len(errs) > 40
    assert np.median(errs) < 3.0
    assert np.percentile(errs, 95) < 6.0


def test_events_only_where_objects_are_without_noise(freefall_clean):
    # black background, no noise: every event lies on a ball's disc (plus the low-pass tail)
    rec, whole = freefall_clean
    ev = whole.events
    near = np.zeros(len(ev), bool)
    for o in rec.truth["objects"]:
        tr = np.array(o["track"], dtype=float)
        r = o["appearance"]["diameter_px"] / 2
        sel = (ev.t >= tr[0, 0]) & (ev.t <= tr[-1, 0])
        cx = np.interp(ev.t[sel], tr[:, 0], tr[:, 1])
        cy = np.interp(ev.t[sel], tr[:, 0], tr[:, 2])
        d = np.hypot(ev.x[sel] - cx, ev.y[sel] - cy)
        idx = np.flatnonzero(sel)
        near[idx[d <= r + 8]] = True
    assert near.mean() > 0.995


def test_frames_at_25_fps_show_the_ball(freefall_clean):
    rec, whole = freefall_clean
    fr = whole.frames
    period = 40_000
    assert np.all(fr.t % period == 0)
    assert np.all(np.diff(fr.t) == period)
    assert fr.images.dtype == np.uint8 and fr.images.shape[1:] == (260, 346)
    exp = rec.truth["frames"]["exposure_us"]
    assert np.all(fr.exposure_us == round(exp))
    seen = 0
    for t, img in zip(fr.t, fr.images):
        mid = t + exp / 2
        for o in rec.truth["objects"]:
            fa, fb = o["t_fully_visible_us"]
            if not (fa <= t and t + exp <= fb):
                continue
            tr = np.array(o["track"], dtype=float)
            cx, cy = int(round(np.interp(mid, tr[:, 0], tr[:, 1]))), int(round(np.interp(mid, tr[:, 0], tr[:, 2])))
            ball = img[cy - 5:cy + 6, cx - 5:cx + 6].astype(float).mean()
            background = np.median(img)
            assert ball > background + 40
            seen += 1
    assert seen >= 2


def test_motion_blur_grows_with_exposure():
    def bright_extent(exposure):
        rec = simulate("freefall", objects=1, seed=3, noise_hz=0, hot_pixels=0, exposure_us=exposure, lead_in_us=0)
        o = rec.truth["objects"][0]
        fa, fb = o["t_fully_visible_us"]
        fr = rec.read_all().frames
        k = next(i for i, t in enumerate(fr.t) if fa <= t and t + exposure <= fb)
        img = fr.images[k].astype(float)
        return int(np.count_nonzero(img > np.median(img) + 15))  # area the ball touched during the exposure

    sharp, blurred = bright_extent(500), bright_extent(12_000)
    assert 0.7 * np.pi * 18**2 < sharp < 1.3 * np.pi * 22**2  # one ball of 36-44 px
    assert blurred > 1.5 * sharp


def test_more_rings_more_events():
    # each ring adds two edges that sweep the ball as it spins: more events per ball, class by class
    counts = []
    for k in range(4):
        rec = simulate("freefall", objects=3, seed=21, labels=[f"rings_{k}"], noise_hz=0, hot_pixels=0, frames=False)
        counts.append(sum(len(c.events) for c in rec.chunks()) / 3)
    assert all(b > 1.05 * a for a, b in zip(counts, counts[1:]))
    assert counts[3] > 1.5 * counts[0]


def test_unknown_scene_and_parameter_are_config_errors():
    with pytest.raises(ConfigError, match="unknown scene"):
        simulate("rain", objects=1)
    with pytest.raises(ConfigError, match="unknown parameter"):
        simulate("freefall", objects=1, ball_colour=3)
    with pytest.raises(ConfigError, match="lo > hi"):
        simulate("freefall", objects=1, spin_hz=(30, 10))
    with pytest.raises(ConfigError, match="unknown label"):
        simulate("conveyor", objects=1, labels=["kidney"])
    with pytest.raises(ConfigError):
        simulate("freefall", objects=-1)
    with pytest.raises(ConfigError, match="hot pixel"):
        simulate("freefall", objects=1, hot_pixels=[(400, 10, 100.0)])


def test_events_do_not_depend_on_the_kernel_buffer(monkeypatch):
    from evsort.datasets.synthetic import simulator

    kw = dict(objects=1, seed=8, frames=True, lead_in_us=1000, tail_us=1000)
    ref = simulate("conveyor", **kw).read_all()
    # a buffer too small for one belt step: the simulator grows it and splits the steps differently
    monkeypatch.setattr(simulator, "_BUFFER_EVENTS", 5000)
    small = simulate("conveyor", **kw).read_all()
    assert small.events == ref.events
    np.testing.assert_array_equal(small.frames.images, ref.frames.images)
