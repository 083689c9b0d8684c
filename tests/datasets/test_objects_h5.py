"""The object data-set file: round trip, random access, streaming memory, bad files."""

from __future__ import annotations

import pickle
import tracemalloc

import h5py
import numpy as np
import pytest

from evsort.datasets.objects_h5 import (
    EVENT_CHUNK,
    FORMAT_VERSION,
    ObjectDataset,
    ObjectDatasetWriter,
    is_object_dataset,
)
from evsort.inspection.errors import ConfigError, FormatError
from evsort.inspection.events import Events
from evsort.inspection.objects import ObjectSample


def _write(path, samples, **kw):
    kw.setdefault("flush_events", 5000)
    with ObjectDatasetWriter(path, 60, (346, 260), generator={"scene": "test", "seed": 7}, **kw) as w:
        for s in samples:
            w.append(s)
    return path


@pytest.mark.parametrize("compression", ["gzip", "lzf", "none"])
def test_round_trip_is_byte_exact(tmp_path, samples, same_sample, compression):
    path = _write(tmp_path / "d.h5", samples, compression=compression)
    ds = ObjectDataset(path)
    assert len(ds) == len(samples)
    for a, b in zip(samples, ds):
        same_sample(a, b)
    assert ds.roi_size == 60 and ds.sensor_size == (346, 260)
    assert ds.class_names == ["rings_0", "rings_1"]
    assert ds.generator == {"scene": "test", "seed": 7}
    expected = [-1 if s.label is None else ds.class_names.index(s.label) for s in samples]
    assert ds.labels.tolist() == expected


def test_file_is_chunked_compressed_and_plain_hdf5(tmp_path, samples):
    path = _write(tmp_path / "d.h5", samples)
    with h5py.File(path, "r") as f:
        assert f.attrs["evsort_format"] == "evsort.objects" and f.attrs["format_version"] == FORMAT_VERSION
        assert bool(f.attrs["complete"]) and int(f.attrs["n_samples"]) == len(samples)
        t = f["events/t"]
        assert t.chunks == (EVENT_CHUNK,) and t.compression == "gzip" and t.shuffle
        assert t.shape[0] == sum(s.n_events for s in samples)
        # the index alone locates any sample's events
        row = f["index"][7]
        seg = t[row["event_start"] : row["event_start"] + row["event_count"]]
        assert np.array_equal(seg, samples[7].events.t)


def test_random_access_reads_only_the_sample_slice(tmp_path, samples, same_sample, monkeypatch):
    path = _write(tmp_path / "d.h5", samples)
    ds = ObjectDataset(path)
    order = np.random.default_rng(3).permutation(len(samples))
    for i in order:
        same_sample(samples[i], ds[int(i)])
    same_sample(samples[-1], ds[-1])
    # reading sample i touches only its own slice of the event columns
    reads = []
    original = ObjectDataset._read_events

    def spy(self, start, count):
        reads.append((start, count))
        return original(self, start, count)

    monkeypatch.setattr(ObjectDataset, "_read_events", spy)
    ds[5]
    r = ds.index[5]
    assert reads == [(int(r["event_start"]), int(r["event_count"]))]
    with pytest.raises(IndexError, match="out of range"):
        ds[len(samples)]
    with pytest.raises(IndexError):
        ds[-len(samples) - 1]


def test_subset_batches_and_numpy_access(tmp_path, samples, same_sample):
    path = _write(tmp_path / "d.h5", samples)
    ds = ObjectDataset(path)
    sub = ds.subset([9, 2, 30])
    assert len(sub) == 3 and sub.labels.tolist() == ds.labels[[9, 2, 30]].tolist()
    same_sample(samples[2], sub[1])
    subsub = sub.subset([2])
    same_sample(samples[30], subsub[0])
    assert subsub.file_rows.tolist() == [30]
    mask = ds.labels == 0
    assert len(ds.subset(mask)) == int(mask.sum())
    with pytest.raises(IndexError):
        ds.subset([40])

    batches = list(ds.iter_batches(16))
    assert [len(b) for b in batches] == [16, 16, 8]
    for a, b in zip(samples, [s for batch in batches for s in batch]):
        same_sample(a, b)
    shuffled = [s.object_id for b in ds.iter_batches(7, shuffle=True, seed=5) for s in b]
    assert sorted(shuffled) == list(range(40)) and shuffled != list(range(40))
    assert shuffled == [s.object_id for b in ds.iter_batches(7, shuffle=True, seed=5) for s in b]
    assert [len(b) for b in ds.iter_batches(16, drop_last=True)] == [16, 16]

    arrays = list(sub.iter_batches(2, as_arrays=True))
    first = arrays[0]
    assert first.indices.tolist() == [0, 1] and first.labels.tolist() == sub.labels[:2].tolist()
    k0 = samples[9].n_events
    assert first.offsets.tolist() == [0, k0, k0 + samples[2].n_events]
    assert np.array_equal(first.x[k0:], samples[2].events.x)
    t, x, y, p = ds.event_arrays(11)
    assert np.array_equal(t, samples[11].events.t) and p.dtype == np.int8


def test_pickled_dataset_reopens_lazily(tmp_path, samples, same_sample):
    ds = ObjectDataset(_write(tmp_path / "d.h5", samples)).subset([3, 4])
    clone = pickle.loads(pickle.dumps(ds))
    same_sample(samples[4], clone[1])
    ds.close()
    same_sample(samples[3], ds[0])  # closed handles reopen on access


def test_append_mode_continues_the_file(tmp_path, samples, same_sample):
    path = _write(tmp_path / "d.h5", samples[:25])
    with ObjectDatasetWriter(path, 60, (346, 260), mode="a") as w:
        assert len(w) == 25
        for s in samples[25:]:
            w.append(s)
    ds = ObjectDataset(path)
    assert len(ds) == 40 and ds.generator == {"scene": "test", "seed": 7}
    for a, b in zip(samples, ds):
        same_sample(a, b)
    with pytest.raises(ConfigError, match="ROI 60"):
        ObjectDatasetWriter(path, 90, (346, 260), mode="a")


def test_writer_memory_stays_bounded(tmp_path, sample_factory):
    """Writing ~100 MB of events keeps the writer's buffers near flush_events, not the total."""
    rng = np.random.default_rng(0)
    proto = sample_factory(rng, 0, n_events=100_000)
    flush = 200_000
    path = tmp_path / "big.h5"
    tracemalloc.start()
    try:
        with ObjectDatasetWriter(path, 60, (346, 260), flush_events=flush, compression="lzf") as w:
            base = tracemalloc.get_traced_memory()[0]
            tracemalloc.reset_peak()
            for i in range(80):  # 8 M events, 104 MB of columns
                w.append(ObjectSample(i, 60, proto.events, 0, 1, proto.track, label="a"))
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    total_bytes = 80 * 100_000 * 13
    # pending samples share one Events, so the buffer itself is tiny; the flush
    # concatenates ~(flush + one sample) events of 13 bytes
    assert peak < 4 * (flush + 100_000) * 13
    assert peak < total_bytes / 10
    assert len(ObjectDataset(path)) == 80


def test_writer_refuses_samples_that_do_not_fit(tmp_path, sample_factory):
    rng = np.random.default_rng(0)
    with ObjectDatasetWriter(tmp_path / "d.h5", 60, (346, 260), class_names=["a", "b"]) as w:
        s = sample_factory(rng, 0, labels=("a",))
        w.append(s)
        with pytest.raises(ConfigError, match="label 'c'"):
            w.append(sample_factory(rng, 0, labels=("c",)))
        bad = sample_factory(rng, 0, roi=90, labels=("a",))
        with pytest.raises(ConfigError, match="ROI 90"):
            w.append(bad)
        outside = ObjectSample(
            1, 60, Events([1, 2], [3, 60], [0, 0], [1, 1], 60, 60), 0, 2, np.zeros((1, 5)), label="a"
        )
        with pytest.raises(ConfigError, match="outside"):
            w.append(outside)
        backwards = ObjectSample(
            1, 60, Events([5, 2], [3, 4], [0, 0], [1, 1], 60, 60), 0, 2, np.zeros((1, 5)), label="a"
        )
        with pytest.raises(ConfigError, match="backwards"):
            w.append(backwards)
    assert len(ObjectDataset(tmp_path / "d.h5")) == 1


def test_exception_inside_with_block_leaves_a_readable_file(tmp_path, samples, same_sample):
    path = tmp_path / "d.h5"
    with pytest.raises(RuntimeError):
        with ObjectDatasetWriter(path, 60, (346, 260)) as w:
            for s in samples[:5]:
                w.append(s)
            raise RuntimeError("input broke")
    ds = ObjectDataset(path)
    assert len(ds) == 5
    same_sample(samples[4], ds[4])


def test_foreign_and_corrupt_files_raise_format_error(tmp_path, samples):
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5 at all")
    with pytest.raises(FormatError, match="not an HDF5 file") as e:
        ObjectDataset(text)
    assert str(text) in str(e.value)

    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["data"] = np.arange(3)
    with pytest.raises(FormatError, match="not an evsort object data set"):
        ObjectDataset(foreign)
    assert (
        not is_object_dataset(foreign)
        and not is_object_dataset(text)
        and not is_object_dataset(tmp_path / "missing.h5")
    )
    assert is_object_dataset(_write(tmp_path / "ours.h5", samples[:1]))

    with pytest.raises(FormatError, match="no such file"):
        ObjectDataset(tmp_path / "missing.h5")

    newer = _write(tmp_path / "newer.h5", samples[:2])
    with h5py.File(newer, "r+") as f:
        f.attrs["format_version"] = FORMAT_VERSION + 1
    with pytest.raises(FormatError, match="version"):
        ObjectDataset(newer)

    truncated = _write(tmp_path / "trunc.h5", samples[:6])
    with h5py.File(truncated, "r+") as f:
        f["events/t"].resize(3, axis=0)
        f["events/x"].resize(3, axis=0)
        f["events/y"].resize(3, axis=0)
        f["events/p"].resize(3, axis=0)
    with pytest.raises(FormatError, match="truncated"):
        ObjectDataset(truncated)

    cut = tmp_path / "cut.h5"
    data = _write(tmp_path / "whole.h5", samples).read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="cut.h5"):
        ObjectDataset(cut)


def test_iteration_reads_in_bounded_runs(tmp_path, samples, same_sample, monkeypatch):
    path = _write(tmp_path / "d.h5", samples)
    ds = ObjectDataset(path)
    reads = []
    original = ObjectDataset._read_events

    def spy(self, start, count):
        reads.append(count)
        return original(self, start, count)

    monkeypatch.setattr(ObjectDataset, "_read_events", spy)
    monkeypatch.setattr(ObjectDataset, "ITER_EVENTS", 5000)
    got = list(ds)
    assert len(got) == len(samples)
    for a, b in zip(samples, got):
        same_sample(a, b)
    biggest = max(s.n_events for s in samples)
    assert len(reads) > 1 and max(reads) <= max(5000, biggest)
    assert sum(reads) == sum(s.n_events for s in samples)
    sub = ds.subset([5, 1, 2])  # not back to back in the file: read one by one
    reads.clear()
    assert [s.object_id for s in sub] == [5, 1, 2]


def test_damaged_files_are_walked_apart_before_h5py_opens_them(tmp_path, samples, monkeypatch):
    """Opening goes through hdf5_guard (a libhdf5 crash there would kill the process); damage is a FormatError."""
    from evsort.inspection.io import hdf5_guard

    p = _write(tmp_path / "objects.h5", samples)
    walked = []
    real_inspect = hdf5_guard.inspect
    monkeypatch.setattr(hdf5_guard, "inspect", lambda path, **kw: walked.append(str(path)) or real_inspect(path, **kw))
    assert is_object_dataset(p)
    assert len(ObjectDataset(p)) == len(samples)
    assert walked and all(w == str(p) for w in walked)
    cut = tmp_path / "cut.h5"
    cut.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    assert not is_object_dataset(cut)
    with pytest.raises(FormatError):
        ObjectDataset(cut)
