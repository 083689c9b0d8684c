"""Hand-made ROI streams for the representation tests."""

from __future__ import annotations

import numpy as np

from evsort.inspection.events import Events


def make(rows, width=6, height=5) -> Events:
    """Events from ``[(t, x, y, p), ...]``."""
    a = np.asarray(rows, dtype=np.int64).reshape(-1, 4)
    return Events(a[:, 0], a[:, 1], a[:, 2], a[:, 3], width, height)


def random_events(n=500, width=12, height=9, span_us=5000, seed=0) -> Events:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, span_us, n))
    return Events(t, rng.integers(0, width, n), rng.integers(0, height, n), rng.choice([-1, 1], n), width, height)
