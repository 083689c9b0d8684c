"""Fixtures of the data-set tests: hand-made object samples."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.events import Events, Frames
from evsort.inspection.objects import ObjectSample


def make_sample(
    rng: np.random.Generator, i: int, roi: int = 60, n_events: int | None = None, labels=("rings_0", "rings_1")
) -> ObjectSample:
    """A random but valid sample; every optional field varies with ``i``."""
    n = int(rng.integers(0, 2000)) if n_events is None else n_events
    t0 = int(rng.integers(0, 10**9))
    t = t0 + np.sort(rng.integers(0, 60_000, n))
    events = Events(
        t, rng.integers(0, roi, n), rng.integers(0, roi, n), rng.choice(np.array([-1, 1], np.int8), n), roi, roi
    )
    frames = None
    if i % 3 == 1:
        k = int(rng.integers(1, 3))
        exp = rng.integers(100, 20_000, k) if i % 2 else None
        frames = Frames(t0 + np.arange(k) * 40_000, rng.integers(0, 256, (k, roi, roi), dtype=np.uint8), exp)
    elif i % 3 == 2:
        frames = Frames(np.empty(0, np.int64), np.empty((0, roi, roi), np.uint8))
    track = rng.normal(size=(int(rng.integers(1, 70)), 5))
    return ObjectSample(
        object_id=i,
        roi_size=roi,
        events=events,
        t_start_us=t0,
        t_end_us=t0 + 60_000,
        track=track,
        fully_visible_us=(t0 + 10, t0 + 50_000) if i % 2 else None,
        frames=frames,
        label=labels[i % len(labels)] if i % 5 != 4 else None,
        source=f"rec{i % 3}.aedat4" if i % 4 else None,
        sensor_size=(346, 260),
        window_us=(t0 + 100, t0 + 2600) if i % 4 == 3 else None,
    )


def assert_same_sample(a: ObjectSample, b: ObjectSample) -> None:
    """Field by field, arrays byte-exact (features are not stored)."""
    assert a.object_id == b.object_id and a.roi_size == b.roi_size
    for col in "txyp":
        ca, cb = getattr(a.events, col), getattr(b.events, col)
        assert ca.dtype == cb.dtype and ca.tobytes() == cb.tobytes()
    assert a.events.sensor_size == b.events.sensor_size
    assert (a.t_start_us, a.t_end_us) == (b.t_start_us, b.t_end_us)
    assert a.track.tobytes() == b.track.tobytes() and a.track.shape == b.track.shape
    assert a.fully_visible_us == b.fully_visible_us and a.window_us == b.window_us
    assert a.label == b.label and a.source == b.source and a.sensor_size == b.sensor_size
    if a.frames is None:
        assert b.frames is None
    else:
        assert b.frames is not None and len(a.frames) == len(b.frames)
        assert a.frames.t.tobytes() == b.frames.t.tobytes()
        if len(a.frames):
            assert a.frames.images.dtype == b.frames.images.dtype
            assert a.frames.images.tobytes() == b.frames.images.tobytes()
        if a.frames.exposure_us is None:
            assert b.frames.exposure_us is None
        else:
            assert a.frames.exposure_us.tobytes() == b.frames.exposure_us.tobytes()


@pytest.fixture
def samples():
    rng = np.random.default_rng(1234)
    return [make_sample(rng, i) for i in range(40)]


@pytest.fixture
def sample_factory():
    return make_sample


@pytest.fixture
def same_sample():
    return assert_same_sample
