"""Sensor noise that does not depend on the scene: background activity and hot pixels.

Background activity (thermal leak and junction noise) is a Poisson process of
``rate_hz`` events per second per pixel, uncorrelated in space and time, with
ON events in a share ``on_fraction``. Hot pixels fire at a high, nearly regular
rate: a renewal process whose intervals are Gamma-distributed (shape 4, so the
coefficient of variation is 0.5), mostly of one polarity.

Both are generated per fixed time segment from a random stream keyed by the
recording seed and the segment index, so a recording is the same however it is
consumed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Shape of the Gamma distribution of a hot pixel's intervals.
HOT_GAMMA_SHAPE = 4.0


@dataclass(frozen=True)
class HotPixel:
    """A pixel that fires at ``rate_hz`` regardless of the scene, ON with probability ``on_fraction``."""

    x: int
    y: int
    rate_hz: float
    on_fraction: float


def background_activity(rng: np.random.Generator, t0_us: int, t1_us: int, width: int, height: int, rate_hz: float,
                        on_fraction: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Background-activity events in ``[t0_us, t1_us)`` as unsorted columns ``(t, x, y, p)``."""
    span = t1_us - t0_us
    lam = rate_hz * width * height * span * 1e-6
    n = int(rng.poisson(lam)) if lam > 0 else 0
    t = rng.integers(t0_us, t1_us, n, dtype=np.int64) if n else np.empty(0, np.int64)
    pix = rng.integers(0, width * height, n) if n else np.empty(0, np.int64)
    p = np.where(rng.random(n) < on_fraction, 1, -1).astype(np.int8)
    return t, (pix % width).astype(np.uint16), (pix // width).astype(np.uint16), p


class HotPixelSource:
    """Renewal processes of the hot pixels, advanced segment by segment.

    Parameters
    ----------
    hot : list of HotPixel
    rng : numpy Generator
        Stream of this recording's hot-pixel randomness.
    """

    def __init__(self, hot: list[HotPixel], rng: np.random.Generator):
        self.hot = hot
        self.rng = rng
        # random phase: the first event of each hot pixel falls anywhere in its first interval
        self.next_t = [rng.uniform(0, 1e6 / h.rate_hz) if h.rate_hz > 0 else np.inf for h in hot]

    def events(self, t0_us: int, t1_us: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Hot-pixel events in ``[t0_us, t1_us)`` (call with consecutive segments)."""
        ts, xs, ys, ps = [], [], [], []
        for k, h in enumerate(self.hot):
            if h.rate_hz <= 0:
                continue
            mean = 1e6 / h.rate_hz
            scale = mean / HOT_GAMMA_SHAPE
            nt = self.next_t[k]
            parts = []
            while nt < t1_us:
                # draw a batch of intervals at once; the last arrival past t1 carries over
                m = int((t1_us - nt) / mean * 1.25) + 8
                arr = nt + np.concatenate(([0.0], np.cumsum(self.rng.gamma(HOT_GAMMA_SHAPE, scale, m))))
                inside = arr[arr < t1_us]
                parts.append(inside)
                if len(inside) < len(arr):
                    nt = float(arr[len(inside)])
                else:
                    nt = float(arr[-1]) + float(self.rng.gamma(HOT_GAMMA_SHAPE, scale))
            self.next_t[k] = nt
            times = np.concatenate(parts) if parts else np.empty(0)
            times = times[times >= t0_us]
            if len(times):
                n = len(times)
                ts.append(np.floor(np.asarray(times)).astype(np.int64))
                xs.append(np.full(n, h.x, np.uint16))
                ys.append(np.full(n, h.y, np.uint16))
                ps.append(np.where(self.rng.random(n) < h.on_fraction, 1, -1).astype(np.int8))
        if not ts:
            return np.empty(0, np.int64), np.empty(0, np.uint16), np.empty(0, np.uint16), np.empty(0, np.int8)
        return np.concatenate(ts), np.concatenate(xs), np.concatenate(ys), np.concatenate(ps)
