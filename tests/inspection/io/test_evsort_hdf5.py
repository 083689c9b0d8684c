"""evsort's own HDF5 format: round trips, streaming, recognition beside other HDF5 files, bad files."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.events import Events, Frames, Imu, RecordingChunk, Triggers
from evsort.inspection.io import detect_format, open_recording, open_writer
from evsort.inspection.io.evsort_hdf5 import (
    EVENT_CHUNK,
    EvsortHdf5Reader,
    EvsortHdf5Writer,
    is_evsort_hdf5,
)


def _events(n: int, w=346, h=260, seed=0) -> Events:
    rng = np.random.default_rng(seed)
    return Events(np.sort(rng.integers(0, 10**7, n)), rng.integers(0, w, n), rng.integers(0, h, n),
                  np.where(rng.integers(0, 2, n) > 0, 1, -1), w, h)


def test_round_trip_events_frames_imu_triggers_in_many_chunks(tmp_path):
    ev = _events(EVENT_CHUNK * 2 + 1234)
    frames = Frames(
        np.array([100, 2_000_000, 9_000_000]),
        np.arange(3 * 260 * 346, dtype=np.uint16).reshape(3, 260, 346) % 1024,
        np.array([50, 60, 70]),
    )
    imu = Imu(np.arange(0, 10**7, 10**6), np.ones((10, 3)), np.full((10, 3), 2.0), np.full(10, 30.0, np.float32))
    trig = Triggers(np.array([5, 6_000_000]), np.array([2, 3]))
    path = tmp_path / "rec.h5"
    with open_writer(path, 346, 260, metadata={"camera": "DAVIS346", "n": 3}) as w:
        assert isinstance(w, EvsortHdf5Writer)
        for i, a in enumerate(range(0, len(ev), 1000)):  # many small writes: buffered
            w.write(RecordingChunk(ev[a : a + 1000], frames=frames if i == 0 else None, imu=imu if i == 1 else None,
                                   triggers=trig if i == 2 else None))
    assert detect_format(path) == "evsort-hdf5"
    with open_recording(path) as r:
        assert (r.width, r.height) == (346, 260)
        assert r.info.event_count == len(ev) and r.info.duration_us == ev.duration_us
        assert r.info.metadata == {"camera": "DAVIS346", "n": 3}
        assert r.info.streams == ["events", "frames", "imu", "triggers"]
        back = r.read_all()
    assert back.events == ev
    assert np.array_equal(back.frames.images, frames.images) and back.frames.exposure_us.tolist() == [50, 60, 70]
    assert np.array_equal(back.imu.gyro, imu.gyro) and np.array_equal(back.imu.temperature, imu.temperature)
    assert back.triggers.t.tolist() == [5, 6_000_000]


def test_datasets_are_chunked_and_compressed(tmp_path):
    path = tmp_path / "c.h5"
    with EvsortHdf5Writer(path, 10, 10) as w:
        w.write(_events(1000, 10, 10))
    with h5py.File(path) as h:
        # fixed-length text (kept out of the unchecksummed global heap): plain h5py reads it as bytes
        assert h.attrs["format"] == b"evsort-events" and h.attrs["version"] == 1
        assert h.attrs["metadata"] == b"{}"
        for name in "txyp":
            d = h["events"][name]
            assert d.chunks == (EVENT_CHUNK,) and d.compression == "gzip" and d.maxshape == (None,)
            assert d.fletcher32 and d.shuffle
    with EvsortHdf5Writer(tmp_path / "l.h5", 10, 10, compression="lzf") as w:
        w.write(_events(10, 10, 10))
    assert len(EvsortHdf5Reader(tmp_path / "l.h5").read_all().events) == 10


def test_reader_streams_in_bounded_chunks_with_side_streams_in_time(tmp_path):
    ev = _events(10_000, 64, 48)
    frames = Frames(ev.t[[0, 5000, 9999]], np.zeros((3, 48, 64), np.uint8))
    path = tmp_path / "s.h5"
    with EvsortHdf5Writer(path, 64, 48) as w:
        w.write(RecordingChunk(ev, frames=frames))
    chunks = list(EvsortHdf5Reader(path, chunk_events=3000).chunks())
    assert [len(c.events) for c in chunks] == [3000, 3000, 3000, 1000]
    got = [0 if c.frames is None else len(c.frames) for c in chunks]
    assert sum(got) == 3 and got[0] == 1
    for c in chunks:  # a frame travels with the chunk whose events reach its time
        if c.frames is not None:
            assert c.frames.t.max() <= c.events.t[-1]


def test_empty_recording(tmp_path):
    path = tmp_path / "e.h5"
    EvsortHdf5Writer(path, 5, 5).close()
    r = EvsortHdf5Reader(path)
    assert r.info.event_count == 0 and len(r.read_all().events) == 0


def test_a_file_left_by_an_error_is_readable(tmp_path):
    path = tmp_path / "x.h5"
    with pytest.raises(RuntimeError):
        with EvsortHdf5Writer(path, 8, 8) as w:
            w.write(_events(500, 8, 8))
            raise RuntimeError("input broke")
    assert len(EvsortHdf5Reader(path).read_all().events) == 500


def test_other_hdf5_files_are_not_claimed(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as h:
        h.create_group("CD").create_dataset("events", data=np.zeros(3))
    assert not is_evsort_hdf5(path)
    assert not EvsortHdf5Reader.sniff(path.read_bytes()[:64], path)
    with pytest.raises(FormatError, match="evsort root attribute"):
        EvsortHdf5Reader(path)


@pytest.mark.parametrize("damage", ["drop_p", "short_x", "bad_dtype"])
def test_inconsistent_files_are_format_errors(tmp_path, damage):
    path = tmp_path / "d.h5"
    with EvsortHdf5Writer(path, 8, 8) as w:
        w.write(_events(100, 8, 8))
    with h5py.File(path, "a") as h:
        g = h["events"]
        if damage == "drop_p":
            del g["p"]
        elif damage == "short_x":
            g["x"].resize((50,))
        else:
            del g["y"]
            g.create_dataset("y", data=np.zeros(100, np.float32))
    with pytest.raises(FormatError):
        EvsortHdf5Reader(path)


def test_truncated_file_is_a_format_error(tmp_path):
    path = tmp_path / "t.h5"
    with EvsortHdf5Writer(path, 8, 8) as w:
        w.write(_events(200_000, 8, 8))
    data = path.read_bytes()
    cut = tmp_path / "cut.h5"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError):
        EvsortHdf5Reader(cut).read_all()


def test_bad_events_name_their_index(tmp_path):
    path = tmp_path / "b.h5"
    ev = Events(np.array([1, 2, 3]), np.array([0, 9, 1]), np.zeros(3), np.ones(3), 8, 8)
    with EvsortHdf5Writer(path, 8, 8) as w:
        w.write(ev)
    with pytest.raises(FormatError, match=r"/events\[1\]: pixel outside"):
        EvsortHdf5Reader(path).read_all()
    r = EvsortHdf5Reader(path, repair=True)
    assert len(r.read_all().events) == 2 and r.repaired == {"pixel outside the sensor": 1}


def test_large_and_non_ascii_metadata_round_trips(tmp_path):
    """Fixed-length text attributes: JSON is ASCII-escaped; beyond 64 KiB HDF5 1.10 keeps it in a (checksummed) fractal
    heap."""
    path = tmp_path / "m.h5"
    meta = {"notes": "x" * 200_000, "Kamera": "Prüfstand ß"}
    with EvsortHdf5Writer(path, 8, 8, metadata=meta) as w:
        w.write(_events(10, 8, 8))
    assert EvsortHdf5Reader(path).info.metadata == meta
    with h5py.File(path) as h:
        assert h.attrs["metadata"].dtype.kind == "S"
