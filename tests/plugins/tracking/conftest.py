"""Hand-made streams of discs moving along known paths, for tracker tests."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.events import Events, RecordingChunk


def moving_discs(paths, width=346, height=260, radius=20.0, rate_per_ms=600, noise_hz=0.0, seed=0, t_end_us=None):
    """Events on the rim of discs whose centres follow ``paths`` (callables t_us -> (x, y)) during (t0, t1).

    Returns the events (sorted) of all discs plus uniform background noise at ``noise_hz`` per pixel.
    """
    rng = np.random.default_rng(seed)
    ts, xs, ys, ps = [], [], [], []
    for (t0, t1, f) in paths:
        n = int(rate_per_ms * (t1 - t0) / 1000)
        t = np.sort(rng.uniform(t0, t1, n))
        cx, cy = f(t)
        ang = rng.uniform(0, 2 * np.pi, n)
        r = radius + rng.normal(0, 0.7, n)
        x = cx + r * np.cos(ang)
        y = cy + r * np.sin(ang)
        ts.append(t)
        xs.append(x)
        ys.append(y)
        ps.append(np.where(np.cos(ang) > 0, 1, -1))
    t = np.concatenate(ts)
    x = np.concatenate(xs)
    y = np.concatenate(ys)
    p = np.concatenate(ps)
    if noise_hz:
        T = t_end_us or t.max()
        m = rng.poisson(noise_hz * width * height * T / 1e6)
        t = np.concatenate([t, rng.uniform(0, T, m)])
        x = np.concatenate([x, rng.uniform(0, width, m)])
        y = np.concatenate([y, rng.uniform(0, height, m)])
        p = np.concatenate([p, rng.choice([-1, 1], m)])
    keep = (x >= 0) & (y >= 0) & (x < width) & (y < height)
    t, x, y, p = t[keep], x[keep], y[keep], p[keep]
    o = np.argsort(t, kind="stable")
    return Events(t[o].astype(np.int64), x[o].astype(np.uint16), y[o].astype(np.uint16), p[o], width, height)


@pytest.fixture
def disc_stream():
    return moving_discs


def chunks(ev, n=50_000):
    for i in range(0, len(ev), n):
        yield RecordingChunk(ev[i : i + n])
