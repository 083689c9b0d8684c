"""Is a CBW built while the events arrive worth it? (docs/benchmarks.md, "A CBW built while the events arrive").

1. CPU of CBW over a demo sample's whole fully-visible span against the tail left at hand-off (the windows that
   end in the last 500 µs packet need the last T + 500 µs of events).
2. Does the chosen window stay the same when the ROI is placed by the causal (filtered) track — all that exists
   before the hand-off — instead of the smoothed (RTS) one? The same runs with the tracker's smoother replaced by
   the filter's own states.

Run from the repository root: ``python docs/results/latency_study/incremental_cbw.py``.
"""

from __future__ import annotations

import time

import numpy as np

import evsort.plugins.tracking.meanshift as meanshift
from evsort.datasets import demo
from evsort.inspection.batch import prepare_pipeline
from evsort.inspection.io import open_recording
from evsort.inspection.runner import Runner
from evsort.plugins.tracking._table import H_STATE, H_T
from evsort.plugins.windows import cbw, sample_span
from evsort.plugins.windows.functional import contrast_curve

WINDOW_US = {"freefall": 2500, "conveyor": 1500}  # the demo models' T


def samples_of(scene: str, causal: bool) -> list:
    """The samples the classifier gets on the scene's demo (placed by the causal track when ``causal``)."""
    pipe = prepare_pipeline(scene, (), demo.model_path(scene))
    clf = next(s.stage for s in pipe.enabled_steps() if s.kind.value == "classifier")
    seen: list = []
    decide = clf.process

    def keep(sample):
        seen.append(sample)
        return decide(sample)

    clf.process = keep
    smooth = meanshift._table.smooth_rows
    if causal:

        def filtered(hist, rows, order, q):
            return hist[rows, H_T].copy(), hist[rows, H_STATE : H_STATE + 6].reshape(-1, 2, 3).copy()

        meanshift._table.smooth_rows = filtered
    try:
        with open_recording(demo.path(scene)) as r:
            Runner(pipe, warm_up=False).run_all(r)
    finally:
        meanshift._table.smooth_rows = smooth
    return seen


def cpu_us(fn, repeat: int = 7) -> float:
    """Best-of-``repeat`` CPU time of ``fn()`` in µs."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.thread_time_ns()
        fn()
        best = min(best, time.thread_time_ns() - t0)
    return best / 1e3


for scene, length in WINDOW_US.items():
    smoothed, causal = samples_of(scene, False), samples_of(scene, True)
    same, shifts, whole, tail = 0, [], [], []
    for a, b in zip(smoothed, causal):
        wa, wb = cbw(a, window_us=length).best, cbw(b, window_us=length).best
        same += wa == wb
        shifts.append(abs(wa[0] - wb[0]))
        lo, hi = sample_span(a)
        rest = (max(lo, hi - length - 500), hi)
        whole.append(cpu_us(lambda a=a: cbw(a, window_us=length)))
        tail.append(cpu_us(lambda a=a, rest=rest: contrast_curve(a.events, rest, window_us=length, step_us=50)))
    print(f"{scene}: same window {same}/{min(len(smoothed), len(causal))}; start shift median "
          f"{np.median(shifts):.0f} us, max {max(shifts)} us; CBW whole span median {np.median(whole):.0f} us CPU, "
          f"tail left at hand-off {np.median(tail):.0f} us")
