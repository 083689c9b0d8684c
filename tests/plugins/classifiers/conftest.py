"""A tiny object data set two classes apart, small enough that every method trains in seconds."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.datasets.objects_h5 import ObjectDatasetWriter
from evsort.inspection.events import Events, Frames
from evsort.inspection.objects import ObjectSample

ROI = 16
CLASSES = ("blob", "ring")


def make_object(rng: np.random.Generator, i: int, label: str, roi: int = ROI, n: int = 400) -> ObjectSample:
    """Events of a centred blob or of a ring (rotation-invariant, so flips and quarter turns keep the class).

    Every event has an opposite-polarity partner next to it, as an edge moving
    over a textured object gives, so the contrast-based window has something to count.
    """
    c = (roi - 1) / 2
    half = n // 2
    ang = rng.uniform(0, 2 * np.pi, half)
    rad = rng.uniform(0, roi * 0.18, half) if label == "blob" else rng.uniform(roi * 0.33, roi * 0.45, half)
    x = np.clip(np.round(c + rad * np.cos(ang)), 0, roi - 2).astype(np.int64)
    y = np.clip(np.round(c + rad * np.sin(ang)), 0, roi - 1).astype(np.int64)
    t0 = 1_000_000 * (i + 1)
    t = t0 + np.sort(rng.integers(0, 20_000, half))
    tt = np.repeat(t, 2)
    xx = np.stack([x, x + 1], 1).reshape(-1)
    yy = np.repeat(y, 2)
    pp = np.tile(np.array([1, -1], np.int8), half)
    ev = Events(tt, xx, yy, pp, roi, roi)
    img = np.zeros((1, roi, roi), np.uint8)
    img[0, y, x] = 200
    frames = Frames(np.array([t0 + 10_000]), img)
    first, last = (int(tt[0]), int(tt[-1])) if n else (t0, t0)
    return ObjectSample(
        object_id=i,
        roi_size=roi,
        events=ev,
        t_start_us=first,
        t_end_us=last,
        track=np.zeros((1, 5)),
        fully_visible_us=(first, last),
        frames=frames,
        label=label,
        source="tiny",
        sensor_size=(64, 64),
    )


def write_tiny(path, per_class: int = 20, seed: int = 0, roi: int = ROI):
    rng = np.random.default_rng(seed)
    with ObjectDatasetWriter(
        path, roi, (64, 64), class_names=CLASSES, generator={"builder": "tests", "seed": seed}
    ) as w:
        for i in range(per_class * len(CLASSES)):
            w.append(make_object(rng, i, CLASSES[i % len(CLASSES)], roi))
    return path


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    return write_tiny(tmp_path_factory.mktemp("cls") / "tiny.h5")


@pytest.fixture(autouse=True)
def one_thread():
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
