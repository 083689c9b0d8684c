"""Does the CBW window show the ball's texture better than a random window of the same length?

Simulates free-falling balls (the paper's ball scene, ROI 60), cuts them out along
their true tracks, and for each sample with stripes (rings_1..3) compares the
event-only reconstruction of the CBW window and of a random window (T = 2500 µs,
both inside the fully-visible span) with the ball rendered noise-free at the
window's middle: |Pearson correlation| over the pixels inside the ball (eroded 3
px, so the rim does not count). Prints the means, the paired difference with a
bootstrap 95 % interval and how often CBW wins.

Run: ``python docs/representations/cbw_vs_random.py [recordings] [balls per recording]``
(default 6 x 20 balls; a few minutes on one core).
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.ndimage import binary_erosion

from evsort.datasets.cropping import crop_recording
from evsort.datasets.synthetic import simulate
from evsort.datasets.synthetic.render import render_object_image
from evsort.plugins import representations as R
from evsort.plugins.windows import cbw, random_window


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    d = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / d) if d > 0 else 0.0


def main(n_recordings: int = 6, per_recording: int = 20, window_us: int = 2500) -> None:
    scores = {"cbw": [], "random": []}
    for k in range(n_recordings):
        rec = simulate(scene="freefall", objects=per_recording, seed=100 + k, frames=False)
        rows = {o.id: o.row for o in rec.plan.objects}
        for s in crop_recording(rec, 60, span="in_view"):
            if s.fully_visible_us is None or s.label == "rings_0" or not len(s.events):
                continue
            for name in scores:
                if name == "cbw":
                    s.window_us = cbw(s, window_us=window_us).best
                else:
                    s.window_us = random_window(s, window_us=window_us, seed=np.random.default_rng([7, k, s.object_id]))
                truth = render_object_image(rows[s.object_id], sum(s.window_us) / 2, 60)
                inside = binary_erosion(truth > 0.02, iterations=3)
                image = R.reconstruction(s) - 0.5
                scores[name].append(abs(_corr(image[inside], truth[inside])) if inside.sum() >= 50 else np.nan)
    c, r = np.array(scores["cbw"]), np.array(scores["random"])
    ok = ~(np.isnan(c) | np.isnan(r))
    c, r = c[ok], r[ok]
    d = c - r
    boot = np.random.default_rng(0).choice(d, size=(10_000, len(d))).mean(axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    print(f"samples with stripes: {len(d)}")
    print(f"|corr(reconstruction, rendered ball)| inside the ball: CBW {c.mean():.3f}, random {r.mean():.3f}")
    print(f"paired difference {d.mean():+.3f} (bootstrap 95 % interval {lo:+.3f} .. {hi:+.3f}); "
          f"CBW higher in {(d > 0).sum()} of {len(d)}")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:3]))
