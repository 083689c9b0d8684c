"""Cutting samples out of a stream with known tracks: motion compensation, frames, spans."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.datasets.cropping import (
    crop_image,
    crop_objects,
    roi_fully_visible,
    roi_select,
    track_with_velocity,
)
from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events, Frames, RecordingChunk

W, H, ROI, SIDE = 346, 260, 40, 10


def _moving_square_stream(vx_px_per_ms: float, vy_px_per_ms: float, x0: float, y0: float, t_end_ms: int, seed: int = 0):
    """Events of a 10x10 square whose top-left pixel is (x0 + vx t, y0 + vy t) at every whole ms, plus noise.

    The square's centre is the mean of its pixel centres: top-left + 4.5.
    """
    rng = np.random.default_rng(seed)
    ts, xs, ys, ps = [], [], [], []
    track = []
    for ms in range(t_end_ms + 1):
        left, top = x0 + vx_px_per_ms * ms, y0 + vy_px_per_ms * ms
        track.append([ms * 1000, left + (SIDE - 1) / 2, top + (SIDE - 1) / 2])
        if ms % 2 or left != int(left) or top != int(top):
            continue  # events only where the square sits exactly on the pixel grid
        gx, gy = np.meshgrid(np.arange(SIDE), np.arange(SIDE))
        px, py = int(left) + gx.ravel(), int(top) + gy.ravel()
        on = (px >= 0) & (px < W) & (py >= 0) & (py < H)
        k = int(on.sum())
        ts.append(np.full(k, ms * 1000) + rng.integers(0, 1, k))
        xs.append(px[on])
        ys.append(py[on])
        ps.append(rng.choice([-1, 1], k))
    t, x, y, p = np.concatenate(ts), np.concatenate(xs), np.concatenate(ys), np.concatenate(ps)
    square = len(t)
    # background noise far from the square's path
    n = 3000
    nt = np.sort(rng.integers(0, t_end_ms * 1000, n))
    nx, ny = rng.integers(300, W, n), rng.integers(220, H, n)
    t = np.concatenate([t, nt])
    x = np.concatenate([x, nx])
    y = np.concatenate([y, ny])
    p = np.concatenate([p, rng.choice([-1, 1], n)])
    order = np.argsort(t, kind="stable")
    return Events(t[order], x[order], y[order], p[order], W, H), np.array(track), square


def _chunks(ev: Events, size: int, frames: Frames | None = None):
    for s in range(0, len(ev), size):
        part = ev[s : s + size]
        fr = None
        if frames is not None:
            k = (frames.t >= part.t[0]) & ((frames.t < ev.t[s + size]) if s + size < len(ev) else True)
            if k.any():
                fr = Frames(
                    frames.t[k], frames.images[k], None if frames.exposure_us is None else frames.exposure_us[k]
                )
        yield RecordingChunk(part, fr)


def _truth(track, label="rings_2", t_in_view=None):
    return {
        "scene": "test",
        "sensor": [W, H],
        "objects": [
            {
                "id": 7,
                "label": label,
                "t_in_view_us": t_in_view or [0, int(track[-1, 0])],
                "t_fully_visible_us": None,
                "track": track.tolist(),
            }
        ],
    }


@pytest.mark.parametrize("chunk", [97, 1000, 10**6])
def test_moving_square_becomes_static_in_roi(chunk):
    ev, track, n_square = _moving_square_stream(1.0, 0.5, 20, 30, 200)
    (s,) = list(crop_objects(_chunks(ev, chunk), _truth(track), ROI, source="square"))
    assert s.label == "rings_2" and s.object_id == 7 and s.source == "square"
    assert s.n_events == n_square  # every square event, no noise event
    # centre 4.5 px from the top-left: the ROI's left edge is ceil(c - 20) = left - 15
    pixels = set(zip(s.events.x.tolist(), s.events.y.tolist()))
    expected = {(15 + i, 15 + j) for i in range(SIDE) for j in range(SIDE)}
    assert pixels == expected
    assert s.events.sensor_size == (ROI, ROI)
    assert np.all(np.diff(s.events.t) >= 0)
    assert s.t_start_us == 0 and s.t_end_us == int(s.events.t[-1])


def test_track_velocities_and_fully_visible_span():
    ev, track, _ = _moving_square_stream(1.0, 0.5, -20, 30, 300)
    (s,) = list(crop_objects(_chunks(ev, 5000), _truth(track), ROI))
    assert s.track.shape[1] == 5
    assert np.allclose(s.track[:, 3], 1.0) and np.allclose(s.track[:, 4], 0.5)
    # centre x = -15.5 + t_ms: ROI left ceil(t_ms - 35.5) >= 0 from t = 35 ms (ceil(-0.5) = 0)
    assert s.fully_visible_us == (35_000, 300_000)
    assert roi_fully_visible(track[:10], ROI, (W, H)) is None


def test_events_outside_the_view_span_are_excluded():
    ev, track, _ = _moving_square_stream(1.0, 0.0, 20, 30, 200)
    (s,) = list(crop_objects(_chunks(ev, 333), _truth(track, t_in_view=[50_000, 120_000]), ROI))
    assert s.events.t.min() >= 50_000 and s.events.t.max() <= 120_000
    assert s.n_events == 100 * 36  # even ms 50..120: 36 square snapshots


def test_fully_visible_span_option_and_min_events():
    ev, track, _ = _moving_square_stream(1.0, 0.5, -20, 30, 300)
    (s,) = list(crop_objects(_chunks(ev, 5000), _truth(track), ROI, span="fully_visible"))
    assert s.events.t.min() >= 35_000
    assert list(crop_objects(_chunks(ev, 5000), _truth(track), ROI, min_events=10**6)) == []
    with pytest.raises(ConfigError):
        list(crop_objects(_chunks(ev, 5000), _truth(track), ROI, span="sometimes"))


def test_two_objects_at_once_each_get_their_own_events():
    ev1, tr1, n1 = _moving_square_stream(1.0, 0.0, 20, 30, 150, seed=1)
    ev2, tr2, n2 = _moving_square_stream(0.0, 1.0, 200, 10, 150, seed=2)
    t = np.concatenate([ev1.t, ev2.t])
    o = np.argsort(t, kind="stable")
    ev = Events(
        t[o],
        np.concatenate([ev1.x, ev2.x])[o],
        np.concatenate([ev1.y, ev2.y])[o],
        np.concatenate([ev1.p, ev2.p])[o],
        W,
        H,
    )
    truth = {"sensor": [W, H], "objects": [
        {"id": 1, "label": "white", "t_in_view_us": [0, 150_000], "track": tr1.tolist()},
        {"id": 2, "label": "borlotti", "t_in_view_us": [0, 150_000], "track": tr2.tolist()},
    ]}
    got = {s.object_id: s for s in crop_objects(_chunks(ev, 700), truth, ROI)}
    assert got[1].n_events == n1 and got[2].n_events == n2
    assert got[2].label == "borlotti"
    for s in got.values():
        assert set(zip(s.events.x.tolist(), s.events.y.tolist())) == {
            (15 + i, 15 + j) for i in range(SIDE) for j in range(SIDE)
        }


def test_frames_are_cropped_at_mid_exposure_and_padded_off_sensor():
    ev, track, _ = _moving_square_stream(1.0, 0.0, 20, 30, 200)
    # frame: the pixel value is its column number, so the crop reveals where it was cut
    cols = np.tile(np.arange(W, dtype=np.uint16), (H, 1))
    frames = Frames(np.array([38_000, 118_000]), np.stack([cols, cols]), np.array([4_000, 4_000]))
    (s,) = list(crop_objects(_chunks(ev, 400, frames), _truth(track), ROI))
    assert s.frames is not None and s.frames.t.tolist() == [38_000, 118_000]
    assert s.frames.exposure_us.tolist() == [4_000, 4_000]
    # mid-exposure 40 ms: centre x = 24.5 + 40 = 64.5, left = ceil(44.5) = 45
    assert s.frames.images.shape == (2, ROI, ROI) and s.frames.images.dtype == np.uint16
    assert s.frames.images[0, 0, 0] == 45 and s.frames.images[1, 0, 0] == 125
    img = np.arange(25).reshape(5, 5)
    c = crop_image(img, -2, 3, 4)
    assert c[0, 2] == img[3, 0] and c[0, 0] == 0 and c[2, 3] == 0


def test_roi_select_kernel_interpolates_between_track_points():
    t = np.array([0, 500, 1000], np.int64)
    x = np.array([10, 15, 20], np.uint16)
    y = np.array([10, 10, 10], np.uint16)
    tt, tx, ty = np.array([0.0, 1000.0]), np.array([10.0, 20.0]), np.array([10.0, 10.0])
    idx, ox, oy = np.empty(3, np.int64), np.empty(3, np.uint16), np.empty(3, np.uint16)
    n = roi_select(t, x, y, tt, tx, ty, 4, idx, ox, oy)
    assert n == 3 and ox[:3].tolist() == [2, 2, 2] and oy[:3].tolist() == [2, 2, 2]


def test_track_with_velocity_finite_differences():
    tr = track_with_velocity([[0, 0, 0], [1000, 2, -1], [2000, 4, -2]])
    assert tr[:, 3].tolist() == [2.0, 2.0, 2.0] and tr[:, 4].tolist() == [-1.0, -1.0, -1.0]
    assert track_with_velocity([[5, 1, 1]])[0, 3:].tolist() == [0.0, 0.0]


def test_malformed_truth_is_a_config_error():
    ev, track, _ = _moving_square_stream(1.0, 0.0, 20, 30, 20)
    bad_track = {
        "sensor": [W, H],
        "objects": [{"id": 1, "label": "a", "t_in_view_us": [0, 9], "track": [[0, 1], [1, 2]]}],
    }
    with pytest.raises(ConfigError, match="object 1: track rows"):
        list(crop_objects(_chunks(ev, 100), bad_track, ROI))
    with pytest.raises(ConfigError, match="'sensor'"):
        list(crop_objects(_chunks(ev, 100), {"objects": []}, ROI))
    with pytest.raises(ConfigError, match="no 'id'"):
        list(crop_objects(_chunks(ev, 100), {"sensor": [W, H], "objects": [{"track": []}]}, ROI))
    # an object never in view yields nothing rather than failing
    unseen = {"sensor": [W, H], "objects": [{"id": 2, "label": "a", "t_in_view_us": None, "track": []}]}
    assert list(crop_objects(_chunks(ev, 100), unseen, ROI)) == []
