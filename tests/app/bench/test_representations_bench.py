"""``evsort bench representations``: the rows it reports, on hand-made samples (no timing asserted)."""

from __future__ import annotations

import numpy as np

from evsort.app.bench.representations import bench_representations
from evsort.inspection.events import Events
from evsort.inspection.objects import ObjectSample


def _sample(k: int, roi: int = 20) -> ObjectSample:
    rng = np.random.default_rng(k)
    n = 2000
    t = np.sort(rng.integers(0, 10_000, n))
    ev = Events(t, rng.integers(0, roi, n), rng.integers(0, roi, n), rng.choice([-1, 1], n), roi, roi)
    return ObjectSample(k, roi, ev, 0, 10_000, np.zeros((0, 5)), fully_visible_us=(0, 10_000))


def test_rows_cover_cbw_every_representation_and_tonic_on_the_same_samples():
    rows = bench_representations([_sample(k) for k in range(3)], repeat=1, tonic_hats_samples=1, label="few")
    by = {(r.task, r.implementation, r.extra.get("note")): r for r in rows}
    tasks = {r.task for r in rows if r.implementation == "evsort"}
    assert tasks == {"cbw", "histogram", "time_surface", "recency", "voxel_grid", "spikes", "reconstruction", "hats",
                     "matrixlstm_input"}
    cbw = by[("cbw", "evsort", None)]
    assert cbw.extra["samples"] == 3 and cbw.events == 6000 and cbw.extra["events_per_sample"] == 2000
    assert {r.extra["set"] for r in rows} == {"few"}
    for r in rows:
        assert {"samples", "ms_per_sample", "cpu_ms_per_sample"} <= set(r.extra) and r.seconds > 0
        d = r.as_dict()
        assert {"task", "implementation", "events", "seconds", "mev_per_s"} <= set(d)
    if any(r.implementation == "tonic" for r in rows):  # tonic installed (the bench extra)
        tonic_hats = by[("hats", "tonic", None)]
        mine = by[("hats", "evsort", "tonic's samples")]
        assert tonic_hats.extra["samples"] == mine.extra["samples"] == 1 and tonic_hats.events == mine.events
        assert mine.extra["speedup_vs_tonic"] > 0
        assert by[("voxel_grid", "evsort", None)].extra["speedup_vs_tonic"] > 0
