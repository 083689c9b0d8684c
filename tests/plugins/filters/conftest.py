"""Helpers for the filter tests: hand-made streams and running a stage over packets."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.events import Events
from evsort.inspection.packets import Packet


def make(rows, width=16, height=12) -> Events:
    """Events from ``[(t, x, y, p), ...]``."""
    a = np.asarray(rows, dtype=np.int64).reshape(-1, 4)
    return Events(a[:, 0], a[:, 1], a[:, 2], a[:, 3], width, height)


def run(stage, events: Events, cuts=()) -> Events:
    """Push ``events`` through ``stage`` as packets cut at the given indices; concatenate the output."""
    bounds = [0, *cuts, len(events)]
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        part = events[a:b]
        t0 = int(part.t[0]) if len(part) else 0
        t1 = int(part.t[-1]) + 1 if len(part) else 1
        out.append(stage.process(Packet(part, t0, t1)).events)
    return Events.concatenate(out, out[0].width, out[0].height)


def random_stream(n=4000, width=20, height=15, span_us=40_000, seed=0) -> Events:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, span_us, n))
    # clustered pixels so that support actually happens
    x = np.clip(rng.normal(width / 2, width / 4, n).round(), 0, width - 1)
    y = np.clip(rng.normal(height / 2, height / 4, n).round(), 0, height - 1)
    p = np.where(rng.random(n) < 0.5, 1, -1)
    return Events(t, x, y, p, width, height)


def stc_reference(events: Events, dt, k, radius, same_polarity, hot=None) -> np.ndarray:
    """The STC rule as documented, written plainly: >= k distinct neighbours (own pixel
    excluded) whose newest earlier event (same polarity if asked) is at most dt old;
    every event updates; events of ``hot`` pixels (bool image) are dropped first."""
    w, h = events.width, events.height
    last = np.full((2, h, w), -(10**15), dtype=np.int64)
    keep = np.zeros(len(events), bool)
    for i in range(len(events)):
        t, x, y, p = int(events.t[i]), int(events.x[i]), int(events.y[i]), int(events.p[i])
        if hot is not None and hot[y, x]:
            continue
        pl = 1 if (same_polarity and p > 0) else 0
        n = 0
        for v in range(max(0, y - radius), min(h, y + radius + 1)):
            for u in range(max(0, x - radius), min(w, x + radius + 1)):
                if (u, v) != (x, y) and t - last[pl, v, u] <= dt:
                    n += 1
        keep[i] = n >= k
        last[pl, y, x] = t
    return keep


@pytest.fixture
def reference():
    return stc_reference


@pytest.fixture
def ev():
    return make


@pytest.fixture
def run_stage():
    return run


@pytest.fixture
def stream():
    return random_stream
