"""The objects panel's store: a few kB per object whatever the count, returning objects found through an index."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("PySide6")

from evsort.app.gui import objects_panel  # noqa: E402
from evsort.app.gui.objects_panel import SAME_END_US, SPAN_BUCKET_US, ObjectStore  # noqa: E402
from evsort.inspection.events import Events  # noqa: E402
from evsort.inspection.objects import ObjectSample  # noqa: E402

ROI = 60


def _sample(i: int, *, t0: int | None = None, life_us: int = 120_000, n: int = 2000, x: float = 100.0,
            rows: int = 120) -> ObjectSample:
    """A ball-like object: a blob of ``n`` events in its ROI, falling down the sensor at column ``x``."""
    rng = np.random.default_rng(i)
    t0 = i * 200_000 if t0 is None else t0
    t = np.sort(rng.integers(t0, t0 + life_us, n))
    ev = Events(t, np.clip(rng.normal(ROI / 2, 8, n), 0, ROI - 1).astype(np.uint16),
                np.clip(rng.normal(ROI / 2, 8, n), 0, ROI - 1).astype(np.uint16),
                np.where(rng.random(n) < 0.5, 1, -1).astype(np.int8), ROI, ROI)
    tt = np.linspace(t[0], t[-1], rows)
    y = 20 + 2.0 * (tt - t0) / 1000  # 2 px/ms from where it came in
    track = np.stack([tt, np.full(rows, x), y, np.zeros(rows), np.full(rows, 2.0)], axis=1)
    return ObjectSample(i, ROI, ev, int(t[0]), int(t[-1]), track, sensor_size=(346, 260))


def _retained_per_object(samples) -> float:
    """Bytes the store allocates and keeps per object (tracemalloc), holding no events (budget 0)."""
    from evsort.app.bench.memory_cli import store_bytes_per_object

    per_object, store = store_bytes_per_object(samples)
    assert len(store) == len(samples) and store.held_events == samples[-1].n_events  # only the newest held
    return per_object


def test_the_store_keeps_a_few_kb_per_object_on_ten_times_the_objects():
    ObjectStore(max_events=0).add(_sample(0))  # compile the thumbnail kernel outside the measurement
    one = _retained_per_object([_sample(i) for i in range(60)])
    ten = _retained_per_object([_sample(i) for i in range(600)])
    # record with 64 track rows (2.5 kB), a zlib-packed thumbnail (~1.5 kB for this blob; 6.9 kB raw) and the
    # Python objects; the raw thumbnails kept before made it 10.3 kB here
    assert ten <= 5_500, f"{ten:.0f} bytes per object"
    assert ten <= 1.1 * one, f"{one:.0f} -> {ten:.0f} bytes per object: grows with the number of objects"


def test_the_packed_thumbnail_is_the_picture():
    s = _sample(3)
    store = ObjectStore()
    o, _ = store.add(s)
    assert np.array_equal(o.thumb, objects_panel.thumbnail_rgb(s)) and o.thumb.any()
    assert len(o.thumb_z) < o.thumb.nbytes / 2


def test_a_returning_object_is_found_through_the_index(monkeypatch):
    import dataclasses

    store = ObjectStore(max_events=0)
    samples = [_sample(i, n=50, rows=8) for i in range(1000)]
    for s in samples:
        store.add(s)
    calls = []
    real = objects_panel._same_object
    monkeypatch.setattr(objects_panel, "_same_object", lambda q, s: calls.append(1) or real(q, s))
    # one that ends near the edge of an index bucket, seen again ending 4 ms later: in the next bucket
    i = next(i for i in range(500, 1000) if samples[i].t_end_us % SAME_END_US > SAME_END_US - 4_000)
    o = store.objects[i]
    again = dataclasses.replace(samples[i], t_end_us=samples[i].t_end_us + 4_000)
    assert again.t_end_us // SAME_END_US == o.record.t_end_us // SAME_END_US + 1
    assert store.find(again) is o and store.row_of(o) == i
    assert len(calls) <= 3, f"{len(calls)} objects compared"  # the linear search compared i + 1
    elsewhere = _sample(i, n=50, rows=8, x=300.0)  # the same times, another place
    assert store.find(elsewhere) is None
    later = dataclasses.replace(samples[i], t_end_us=samples[i].t_end_us + SAME_END_US + 1)  # the same place, too late
    assert store.find(later) is None


def test_the_index_follows_a_refreshed_object_across_buckets():
    store = ObjectStore()
    first = _sample(1, t0=1_000_000, life_us=SAME_END_US - 1_000)  # ends just before a bucket edge
    o, new = store.add(first)
    assert new
    longer = _sample(1, t0=1_000_000, life_us=SAME_END_US + 2_000, n=4000)  # more of it, ending in the next bucket
    assert longer.t_end_us // SAME_END_US == first.t_end_us // SAME_END_US + 1
    assert store.add(longer) == (o, False) and o.record.t_end_us == longer.t_end_us
    assert store.find(longer) is o and store.at(longer.t_end_us) == [o]
    store.clear()
    assert store.find(longer) is None and store.at(longer.t_end_us) == [] and store.add(longer)[0].uid == 1


def test_objects_alive_at_a_time_match_a_scan_of_all():
    rng = np.random.default_rng(5)
    store = ObjectStore(max_events=0)
    for i in range(300):
        # short and long lives, overlapping, in any order (seeks hand objects on out of order)
        life = int(rng.choice([20_000, 150_000, 3 * SPAN_BUCKET_US + 7]))
        store.add(_sample(i, t0=int(rng.integers(0, 5_000_000)), life_us=life, n=30, rows=4, x=float(i)))
    for t in rng.integers(-10_000, 5_500_000, 400):
        want = [o for o in store.objects if o.record.t_start_us <= t <= o.record.t_end_us]
        assert store.at(int(t)) == want
    assert all(store.row_of(o) == r for r, o in enumerate(store.objects))


def test_the_budget_lets_the_least_recently_held_go_first():
    store = ObjectStore(max_events=2500)
    a, _ = store.add(_sample(0, n=1000))
    b, _ = store.add(_sample(1, n=1000))
    store.add(_sample(0, n=1000))  # `a` seen again (a seek): now the most recently held
    c, _ = store.add(_sample(2, n=1000))
    assert (a.held is not None, b.held is None, c.held is not None) == (True, True, True)
    assert store.held_events == 2000
