"""The contrast curve computed in stretches of completed window positions equals the whole curve.

Window ``k`` of CBW covers ``[a + k·step, a + k·step + T)``, so positions ``k0 … k1 - 1`` need only the events up
to ``a + (k1 - 1)·step + T``: a curve built as the events arrive can be computed stretch by stretch with the
public ``contrast_curve``. Random stretch lengths of 1–40 positions on the runner's warm-up disc sample.
"""

from __future__ import annotations

import numpy as np

from evsort.inspection.warm_up import synthetic_sample
from evsort.plugins.windows.functional import contrast_curve

ev = synthetic_sample(60, (346, 260)).events
a, b, T, step = int(ev.t[0]), int(ev.t[-1]) + 1, 2500, 50
starts, whole = contrast_curve(ev, (a, b), window_us=T, step_us=step)
rng = np.random.default_rng(1)
pieces, k = [], 0
while k < starts.shape[0]:
    m = min(starts.shape[0], k + int(rng.integers(1, 40)))
    got_starts, got = contrast_curve(ev, (a + k * step, a + (m - 1) * step + T), window_us=T, step_us=step)
    assert got_starts[0] == starts[k] and got_starts.shape[0] == m - k
    pieces.append(got)
    k = m
equal = np.array_equal(np.concatenate(pieces), whole)
print(f"stretches equal the whole curve: {equal} ({starts.shape[0]} positions)")
