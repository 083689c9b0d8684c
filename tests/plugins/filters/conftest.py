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


@pytest.fixture
def ev():
    return make


@pytest.fixture
def run_stage():
    return run


@pytest.fixture
def stream():
    return random_stream
