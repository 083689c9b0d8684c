"""AEDAT 4.0 reader and writer: real files against SOURCES.md and dv-processing,
round trips through the writer (read back by evsort and by dv-processing),
bounded chunks, and bad input that must end in a FormatError with an offset."""

from __future__ import annotations

import gc
import os
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evsort.app.bench.aedat4 import bench_aedat4
from evsort.inspection.errors import ConfigError, EvsortError, FormatError
from evsort.inspection.events import Events, Frames, Imu, RecordingChunk, Triggers
from evsort.inspection.io import (
    READERS,
    WRITERS,
    detect_format,
    open_recording,
    open_writer,
)
from evsort.inspection.io.aedat4 import MAGIC, Aedat4Reader, Aedat4Writer
from evsort.inspection.io.aedat4 import reader as reader_module

DVX = "aedat4/dvxplorer_320x240_tonic_sample.aedat4"
DAVIS = "aedat4/davis346_trimmed_eventvisionlib_sample.aedat4"
# SOURCES.md: counts and sensor sizes
KNOWN = {
    DVX: dict(
        width=320,
        height=240,
        events=111954,
        frames=0,
        imu=475,
        streams=["events", "imu", "triggers"],
        camera="DVXplorer_DXB00010",
    ),
    DAVIS: dict(
        width=346,
        height=260,
        events=6676,
        frames=4,
        imu=160,
        streams=["events", "frames", "imu", "triggers"],
        camera="DAVIS346_00000002",
    ),
}


# helpers --------------------------------------------------------------------------------
def _dv_read(path: Path) -> dict:
    """Everything dv-processing's MonoCameraRecording decodes from ``path``."""
    dv = pytest.importorskip("dv_processing")
    rec = dv.io.MonoCameraRecording(str(path))
    out: dict = {"resolution": rec.getEventResolution(), "camera": rec.getCameraName()}
    parts = []
    if rec.isEventStreamAvailable():
        while (b := rec.getNextEventBatch()) is not None:
            parts.append(b.numpy())
    out["events"] = np.concatenate(parts) if parts else None
    frames = []
    if rec.isFrameStreamAvailable():
        out["frame_resolution"] = rec.getFrameResolution()
        while (f := rec.getNextFrame()) is not None:
            frames.append((f.timestamp, int(f.exposure.total_seconds() * 1e6), np.array(f.image)))
    out["frames"] = frames
    imu = []
    if rec.isImuStreamAvailable():
        while (b := rec.getNextImuBatch()) is not None:
            imu += [
                (
                    s.timestamp,
                    s.temperature,
                    s.accelerometerX,
                    s.accelerometerY,
                    s.accelerometerZ,
                    s.gyroscopeX,
                    s.gyroscopeY,
                    s.gyroscopeZ,
                )
                for s in b
            ]
    out["imu"] = imu
    trig = []
    if rec.isTriggerStreamAvailable():
        while (b := rec.getNextTriggerBatch()) is not None:
            trig += [(s.timestamp, _trigger_code(s.type)) for s in b]
    out["triggers"] = trig
    return out


def _trigger_code(kind) -> int:
    """dv-processing < 2.1 gives a plain int-convertible enum, 2.1 a pybind11 enum with ``.value`` only."""
    return int(getattr(kind, "value", kind))


def _synthetic(n=20000, width=346, height=260, seed=0) -> RecordingChunk:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 2_000_000, n)).astype(np.int64) + 1_600_000_000_000_000
    ev = Events(
        t, rng.integers(0, width, n), rng.integers(0, height, n), np.where(rng.random(n) < 0.5, 1, -1), width, height
    )
    frames = Frames(
        t[[0, n // 2, n - 1]], rng.integers(0, 256, (3, height, width), dtype=np.uint8), np.array([500, 1000, 2000])
    )
    k = 50
    imu = Imu(
        np.linspace(t[0], t[-1], k).astype(np.int64),
        rng.normal(size=(k, 3)),
        rng.normal(size=(k, 3)),
        rng.normal(30, 1, k).astype(np.float32),
    )
    trig = Triggers(t[[10, 20, 30]], np.array([1, 2, 6]))
    return RecordingChunk(ev, frames, imu, trig)


def _write(path: Path, chunk: RecordingChunk, **kw) -> Path:
    with Aedat4Writer(path, chunk.events.width, chunk.events.height, metadata={"camera": "DAVIS346_test"}, **kw) as w:
        half = len(chunk.events) // 2
        w.write(RecordingChunk(chunk.events[:half], chunk.frames, chunk.imu, chunk.triggers))
        w.write(chunk.events[half:])
    return path


def _read_all(path) -> RecordingChunk:
    with open_recording(path) as r:
        return r.read_all()


def _header_layout(data: bytes) -> tuple[int, int]:
    """(file offset of the IOHeader compression field, offset where the packets start)."""
    n = struct.unpack_from("<i", data, 14)[0]
    base = 18
    root = base + struct.unpack_from("<I", data, base)[0]
    vt = root - struct.unpack_from("<i", data, root)[0]
    comp_off = struct.unpack_from("<H", data, vt + 4)[0]
    return root + comp_off, 18 + n


def _first_packet(data: bytes) -> tuple[int, int, int]:
    """(offset, stream id, payload size) of the first packet."""
    _, start = _header_layout(data)
    sid, size = struct.unpack_from("<ii", data, start)
    return start, sid, size


@pytest.fixture
def synthetic_file(tmp_path) -> tuple[Path, RecordingChunk]:
    chunk = _synthetic()
    return _write(tmp_path / "rec.aedat4", chunk), chunk


# registry -------------------------------------------------------------------------------
def test_registered_and_detected_by_magic(synthetic_file, tmp_path):
    path, _ = synthetic_file
    assert "aedat4" in READERS and "aedat4" in WRITERS
    assert detect_format(path) == "aedat4"
    other = tmp_path / "renamed.dat"
    other.write_bytes(path.read_bytes())
    assert detect_format(other) == "aedat4"  # magic wins over the extension
    w = open_writer(tmp_path / "x.aedat4", 10, 10)
    assert isinstance(w, Aedat4Writer)
    w.close()


# real files -----------------------------------------------------------------------------
@pytest.mark.parametrize("rel", list(KNOWN))
def test_real_file_counts_and_sensor_equal_sources(real, rel):
    want = KNOWN[rel]
    with Aedat4Reader(real(rel)) as r:
        info = r.info
        all_ = r.read_all()
    assert (info.width, info.height) == (want["width"], want["height"])
    assert info.streams == want["streams"]
    assert info.metadata["camera"] == want["camera"]
    assert info.metadata["compression"] == "LZ4"
    assert len(all_.events) == want["events"]
    assert (0 if all_.frames is None else len(all_.frames)) == want["frames"]
    assert len(all_.imu) == want["imu"]


def test_data_table_gives_count_and_duration_up_front(real):
    with Aedat4Reader(real(DVX)) as r:
        ev = r.read_all().events
        assert r.info.event_count == len(ev) == 111954
        assert r.info.duration_us == ev.t[-1] - ev.t[0] == 589917
        assert r.info.metadata["counts"] == {"events": 111954, "imu": 475, "triggers": 0}
    # this file's table has no element counts or timestamps: nothing is made up
    with Aedat4Reader(real(DAVIS)) as r:
        assert r.info.event_count is None and r.info.duration_us is None


@pytest.mark.parametrize("rel", list(KNOWN))
def test_real_file_equals_dv_processing(real, rel):
    path = real(rel)
    ref = _dv_read(path)
    got = _read_all(path)
    ev, arr = got.events, ref["events"]
    assert np.array_equal(ev.t, arr["timestamp"]) and np.array_equal(ev.x, arr["x"]) and np.array_equal(ev.y, arr["y"])
    assert np.array_equal(ev.p, np.where(arr["polarity"] > 0, 1, -1))
    assert (ev.width, ev.height) == tuple(ref["resolution"])
    if ref["frames"]:
        assert np.array_equal(got.frames.t, [f[0] for f in ref["frames"]])
        assert np.array_equal(got.frames.exposure_us, [f[1] for f in ref["frames"]])
        assert np.array_equal(got.frames.images, np.stack([f[2] for f in ref["frames"]]))
    else:
        assert got.frames is None
    imu = np.array(ref["imu"])
    assert np.array_equal(got.imu.t, imu[:, 0].astype(np.int64))
    assert np.allclose(got.imu.temperature, imu[:, 1], rtol=0, atol=1e-6)
    assert np.allclose(got.imu.accel, imu[:, 2:5], rtol=0, atol=1e-6)
    assert np.allclose(got.imu.gyro, imu[:, 5:8], rtol=0, atol=1e-6)
    if ref["triggers"]:
        assert np.array_equal(got.triggers.t, [x[0] for x in ref["triggers"]])
        assert np.array_equal(got.triggers.kind, [x[1] for x in ref["triggers"]])
    else:
        assert got.triggers is None


def test_real_chunks_point_at_their_packets(real):
    path = real(DAVIS)
    data = path.read_bytes()
    for c in Aedat4Reader(path).chunks():
        for off in c.extra["packet_offsets"]:
            sid, size = struct.unpack_from("<ii", data, int(off))
            assert sid == 0 and size > 0  # each recorded offset is an event packet header
        assert c.extra["byte_offset"] <= int(c.extra["packet_offsets"][0])


# writer round trips -----------------------------------------------------------------------
@pytest.mark.parametrize("compression", ["lz4", "lz4_high", "zstd", "none"])
def test_round_trip_exact(tmp_path, compression):
    chunk = _synthetic()
    path = _write(tmp_path / f"rt_{compression}.aedat4", chunk, compression=compression)
    with Aedat4Reader(path) as r:
        got = r.read_all()
        assert r.info.metadata["compression"] == compression.upper()
        assert r.info.streams == ["events", "frames", "imu", "triggers"]
        assert r.info.event_count == len(chunk.events)
        assert r.info.duration_us == chunk.events.duration_us
        assert r.info.metadata["camera"] == "DAVIS346_test"
    assert got.events == chunk.events
    assert np.array_equal(got.frames.t, chunk.frames.t)
    assert np.array_equal(got.frames.exposure_us, chunk.frames.exposure_us)
    assert np.array_equal(got.frames.images, chunk.frames.images)
    assert np.array_equal(got.imu.t, chunk.imu.t)
    assert np.array_equal(got.imu.accel, chunk.imu.accel) and np.array_equal(got.imu.gyro, chunk.imu.gyro)
    assert np.array_equal(got.imu.temperature, chunk.imu.temperature)
    assert np.array_equal(got.triggers.t, chunk.triggers.t) and np.array_equal(got.triggers.kind, chunk.triggers.kind)


@pytest.mark.parametrize("compression", ["lz4", "zstd"])
def test_dv_processing_reads_what_we_write(tmp_path, compression):
    chunk = _synthetic()
    path = _write(tmp_path / "for_dv.aedat4", chunk, compression=compression)
    ref = _dv_read(path)
    arr = ref["events"]
    ev = chunk.events
    assert tuple(ref["resolution"]) == (346, 260) and tuple(ref["frame_resolution"]) == (346, 260)
    assert ref["camera"] == "DAVIS346_test"
    assert np.array_equal(arr["timestamp"], ev.t) and np.array_equal(arr["x"], ev.x) and np.array_equal(arr["y"], ev.y)
    assert np.array_equal(np.where(arr["polarity"] > 0, 1, -1), ev.p)
    assert [f[0] for f in ref["frames"]] == chunk.frames.t.tolist()
    assert [f[1] for f in ref["frames"]] == chunk.frames.exposure_us.tolist()
    for (_, _, img), want in zip(ref["frames"], chunk.frames.images):
        assert np.array_equal(img, want)
    imu = np.array(ref["imu"])
    assert np.array_equal(imu[:, 0].astype(np.int64), chunk.imu.t)
    assert np.allclose(imu[:, 2:5], chunk.imu.accel, atol=0) and np.allclose(imu[:, 5:8], chunk.imu.gyro, atol=0)
    assert ref["triggers"] == list(zip(chunk.triggers.t.tolist(), chunk.triggers.kind.tolist()))


def test_real_file_through_writer_stays_identical(real, tmp_path):
    src = real(DAVIS)
    out = tmp_path / "copy.aedat4"
    with Aedat4Reader(src) as r, Aedat4Writer(out, r.width, r.height, metadata=r.info.metadata) as w:
        for c in r.chunks():
            w.write(c)
    a, b = _read_all(src), _read_all(out)
    assert a.events == b.events
    assert np.array_equal(a.frames.images, b.frames.images) and np.array_equal(a.frames.t, b.frames.t)
    assert np.array_equal(a.frames.exposure_us, b.frames.exposure_us)
    assert np.array_equal(a.imu.accel, b.imu.accel) and np.array_equal(a.triggers.kind, b.triggers.kind)
    ref = _dv_read(out)
    assert len(ref["events"]) == 6676 and len(ref["frames"]) == 4 and ref["camera"] == "DAVIS346_00000002"


@pytest.mark.parametrize(
    "image",
    [
        np.arange(12 * 10 * 3, dtype=np.uint8).reshape(12, 10, 3),  # BGR
        np.arange(12 * 10 * 4, dtype=np.uint8).reshape(12, 10, 4),  # BGRA
        (np.arange(12 * 10, dtype=np.uint16) * 500).reshape(12, 10),  # 16-bit grey
    ],
    ids=["bgr", "bgra", "grey16"],
)
def test_frame_formats_round_trip(tmp_path, image):
    fr = Frames(np.array([5, 10]), np.stack([image, image[::-1].copy()]), np.array([1, 2]))
    path = tmp_path / "f.aedat4"
    with Aedat4Writer(path, 10, 12) as w:
        w.write(RecordingChunk(Events.empty(10, 12), frames=fr))
    got = _read_all(path).frames
    assert got.images.dtype == image.dtype and np.array_equal(got.images, fr.images)
    assert np.array_equal(got.t, fr.t) and np.array_equal(got.exposure_us, fr.exposure_us)


def test_region_of_interest_frames_sit_on_a_sensor_canvas(tmp_path):
    roi = np.full((4, 6), 200, np.uint8)
    canvas = np.zeros((12, 10), np.uint8)
    canvas[5:9, 3:9] = roi
    chunk = RecordingChunk(
        Events.empty(10, 12),
        frames=Frames(np.array([7]), canvas[None], np.array([3])),
        extra={"frame_roi": np.array([[3, 5, 6, 4]])},
    )
    path = tmp_path / "roi.aedat4"
    with Aedat4Writer(path, 10, 12) as w:
        w.write(chunk)
    got = list(Aedat4Reader(path).chunks())
    frames = [c for c in got if c.frames is not None]
    assert len(frames) == 1
    assert np.array_equal(frames[0].frames.images[0], canvas)
    assert frames[0].extra["frame_roi"].tolist() == [[3, 5, 6, 4]]


def test_writer_closes_cleanly_on_exception(tmp_path):
    chunk = _synthetic()
    path = tmp_path / "crash.aedat4"
    with pytest.raises(RuntimeError):
        with Aedat4Writer(path, 346, 260) as w:
            w.write(chunk.events[:5000])
            w.write(chunk.events[5000:12000])
            raise RuntimeError("input broke")
    got = _read_all(path)
    assert got.events == chunk.events[:12000]
    with Aedat4Reader(path) as r:
        assert r.info.metadata["data_table"] == "present" and r.info.event_count == 12000
        assert r.info.streams == ["events"]  # only what was written is declared
    assert len(_dv_read(path)["events"]) == 12000


def test_file_cut_off_before_close_reads_up_to_last_packet(tmp_path):
    chunk = _synthetic()
    path = tmp_path / "killed.aedat4"
    w = Aedat4Writer(path, 346, 260, packet_events=1000)
    w.write(chunk.events[:7000])
    w._f.flush()
    snapshot = path.read_bytes()  # what a killed process leaves: header with no table, whole packets
    w.close()
    cut = tmp_path / "cut.aedat4"
    cut.write_bytes(snapshot)
    with Aedat4Reader(cut) as r:
        assert r.info.metadata["data_table"] == "absent" and r.info.event_count is None
        assert r.read_all().events == chunk.events[:7000]


def test_writer_rejects_what_aedat4_cannot_hold(tmp_path):
    with pytest.raises(FormatError, match="1..32767"):
        Aedat4Writer(tmp_path / "big.aedat4", 40000, 10)
    with pytest.raises(FormatError, match="compression"):
        Aedat4Writer(tmp_path / "c.aedat4", 10, 10, compression="gzip")
    with Aedat4Writer(tmp_path / "o.aedat4", 10, 10) as w:
        with pytest.raises(FormatError, match="outside the 10x10 sensor"):
            w.write(Events([1], [12], [0], [1], 20, 20))
        with pytest.raises(FormatError, match="8- or 16-bit"):
            w.write(
                RecordingChunk(Events.empty(10, 10), frames=Frames(np.array([1]), np.zeros((1, 10, 10), np.float32)))
            )
    assert len(_read_all(tmp_path / "o.aedat4").events) == 0


def test_writer_close_twice_and_write_after_close(tmp_path):
    w = Aedat4Writer(tmp_path / "twice.aedat4", 10, 10)
    w.write(Events([1, 2], [1, 2], [3, 4], [1, -1], 10, 10))
    w.close()
    w.close()
    with pytest.raises(ValueError):
        w.write(Events([3], [1], [1], [1], 10, 10))
    assert len(_read_all(tmp_path / "twice.aedat4").events) == 2


# bounded chunks ---------------------------------------------------------------------------
def test_chunks_are_bounded_and_split_big_packets(tmp_path, monkeypatch):
    chunk = _synthetic(n=50000)
    path = _write(tmp_path / "bounded.aedat4", chunk, packet_events=7000)
    monkeypatch.setattr(reader_module, "CHUNK_EVENTS", 3000)
    with Aedat4Reader(path) as r:
        sizes = [len(c.events) for c in r.chunks()]
        assert max(sizes) <= 3000 and sum(sizes) == 50000
        assert r.read_all().events == chunk.events
    # without the data table's hint the bound holds too
    monkeypatch.setattr(reader_module, "_MAX_TABLE", 0)
    with Aedat4Reader(path) as r:
        assert r.info.event_count is None
        sizes = [len(c.events) for c in r.chunks()]
        assert max(sizes) <= 3000 and sum(sizes) == 50000


def test_packets_are_grouped_into_chunks(tmp_path):
    chunk = _synthetic(n=50000)
    path = _write(tmp_path / "grouped.aedat4", chunk, packet_events=1000)
    chunks = list(Aedat4Reader(path).chunks())
    assert len(chunks) == 1 and len(chunks[0].extra["packet_offsets"]) == 50
    assert np.array_equal(chunks[0].extra["packet_starts"], np.arange(0, 50000, 1000))


# bad input ------------------------------------------------------------------------------
def _stream(path) -> int:
    with Aedat4Reader(path) as r:
        return sum(len(c.events) for c in r.chunks())


def test_wrong_magic(tmp_path, synthetic_file):
    path, _ = synthetic_file
    bad = tmp_path / "bad.aedat4"
    bad.write_bytes(b"#!NOT-AEDAT4\r\n" + path.read_bytes()[14:])
    with pytest.raises(FormatError) as e:
        Aedat4Reader(bad)
    assert e.value.offset == 0
    with pytest.raises(FormatError, match="header does not match"):
        detect_format(bad)
    empty = tmp_path / "empty.aedat4"
    empty.write_bytes(b"")
    with pytest.raises(FormatError, match="empty"):
        Aedat4Reader(empty)


def test_truncated_everywhere_gives_offset(tmp_path, synthetic_file):
    path, chunk = synthetic_file
    data = path.read_bytes()
    _, start = _header_layout(data)
    first, _, size = _first_packet(data)
    cuts = [5, 16, 40, start - 3, start + 4, first + 8 + size // 2, first + 8 + size, len(data) - 300]
    for cut in cuts:
        p = tmp_path / f"cut{cut}.aedat4"
        p.write_bytes(data[:cut])
        with pytest.raises(FormatError) as e:
            _stream(p)
        assert e.value.offset is not None and 0 <= e.value.offset <= cut, (cut, str(e.value))
        assert "truncated" in str(e.value) or "ends" in str(e.value)


def test_truncated_stream_hands_on_the_good_part_first(tmp_path, synthetic_file):
    path, chunk = synthetic_file
    data = path.read_bytes()
    p = tmp_path / "half.aedat4"
    p.write_bytes(data[: len(data) // 2])
    got = []
    with pytest.raises(FormatError):
        for c in Aedat4Reader(p).chunks():
            got.append(c.events)
    ev = Events.concatenate(got, 346, 260)
    assert len(ev) > 0 and ev == chunk.events[: len(ev)]


@pytest.mark.parametrize("value", [0, 3, 4, 9, 0x7F])
def test_flipped_compression_byte(tmp_path, synthetic_file, value):
    path, _ = synthetic_file
    data = bytearray(path.read_bytes())
    at, start = _header_layout(data)
    data[at] = value  # LZ4 -> NONE / ZSTD / ZSTD_HIGH / unknown codes
    bad = tmp_path / "flip.aedat4"
    bad.write_bytes(bytes(data))
    with pytest.raises(FormatError) as e:
        _stream(bad)
    assert e.value.offset is not None
    assert e.value.offset == (18 if value > 4 else start), str(e.value)


def test_corrupt_lz4_frame(tmp_path, synthetic_file):
    path, _ = synthetic_file
    data = bytearray(path.read_bytes())
    first, _, size = _first_packet(data)
    data[first + 8 : first + 12] = b"\0\0\0\0"  # the LZ4 frame magic
    bad = tmp_path / "lz4.aedat4"
    bad.write_bytes(bytes(data))
    with pytest.raises(FormatError, match="LZ4") as e:
        _stream(bad)
    assert e.value.offset == first


def _uncompressed_file(tmp_path) -> tuple[Path, bytearray, int]:
    ev = _synthetic(n=3000).events
    path = tmp_path / "raw.aedat4"
    with Aedat4Writer(path, ev.width, ev.height, compression="none") as w:
        w.write(ev)
    data = bytearray(path.read_bytes())
    return path, data, _first_packet(data)[0]


@pytest.mark.parametrize(
    "patch",
    [
        lambda d, p: struct.pack_into("<I", d, p + 8 + 4, 0x7FFFFF00),  # root offset far outside
        lambda d, p: struct.pack_into("<I", d, p + 8 + 36, 10**6),  # event vector longer than the packet
        lambda d, p: struct.pack_into("<i", d, p + 8 + 24, 5000),  # vtable before the buffer start
        lambda d, p: d.__setitem__(slice(p + 16, p + 20), b"FRME"),  # identifier disagrees with the stream
        lambda d, p: struct.pack_into("<I", d, p + 8, 10**7),  # size prefix larger than the packet
        lambda d, p: struct.pack_into("<i", d, p, 7),  # undeclared stream id
        lambda d, p: struct.pack_into("<i", d, p + 4, -1),  # negative packet length
    ],
    ids=["root", "vector", "vtable", "identifier", "size-prefix", "stream-id", "length"],
)
def test_bad_flatbuffer_offsets(tmp_path, patch):
    path, data, first = _uncompressed_file(tmp_path)
    patch(data, first)
    path.write_bytes(bytes(data))
    with pytest.raises(FormatError) as e:
        _stream(path)
    assert e.value.offset == first, str(e.value)


def test_event_errors_name_the_packet(tmp_path):
    # the third event (first of the second packet) steps back in time
    raw = tmp_path / "raw.aedat4"
    with Aedat4Writer(raw, 10, 10, packet_events=2, compression="none") as w:
        w.write(Events([1, 2, 0, 4], [1, 2, 3, 4], [1, 1, 1, 1], [1, 1, -1, 1], 10, 10))
    data = raw.read_bytes()
    start = _first_packet(data)[0]
    second = start + 8 + struct.unpack_from("<i", data, start + 4)[0]
    with pytest.raises(FormatError, match="event 0 of the event packet: timestamp goes backwards") as e:
        _stream(raw)
    assert e.value.offset == second
    with Aedat4Reader(raw, repair=True) as r:
        assert len(r.read_all().events) == 3 and r.repaired == {"timestamp goes backwards": 1}


@pytest.mark.parametrize("compression", ["none", "lz4"])
@settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_bytes_give_only_format_errors(tmp_path, compression, data):
    base = tmp_path / f"fuzz_base_{compression}.aedat4"
    if not base.exists():
        ev = _synthetic(n=2000).events
        with Aedat4Writer(base, ev.width, ev.height, compression=compression, packet_events=300) as w:
            w.write(RecordingChunk(ev, imu=_synthetic(n=2000).imu, triggers=_synthetic(n=2000).triggers))
    raw = bytearray(base.read_bytes())
    cut = data.draw(st.integers(len(MAGIC), len(raw)))
    raw = raw[:cut]
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] ^= 1 << data.draw(st.integers(0, 7))
    p = tmp_path / "fuzzed.aedat4"
    p.write_bytes(bytes(raw))
    try:
        with Aedat4Reader(p) as r:
            for c in r.chunks():
                assert len(c.events) <= reader_module.CHUNK_EVENTS
    except EvsortError as e:
        assert isinstance(e, FormatError) and (e.offset is not None or e.line is not None), str(e)


# benchmark helper -----------------------------------------------------------------------------
def test_bench_rows(synthetic_file):
    path, chunk = synthetic_file
    rows = bench_aedat4(path, repeat=1)
    impls = [r.implementation for r in rows]
    assert impls[0] == "evsort" and all(r.task == "read aedat4" for r in rows)
    assert all(r.events == len(chunk.events) and r.seconds > 0 for r in rows)
    try:
        import dv_processing  # noqa: F401

        assert impls == ["evsort", "dv-processing"]
    except ImportError:
        assert impls == ["evsort"]


# reading ahead and stream selection ---------------------------------------------------------
def test_read_ahead_thread_gives_the_same_chunks_and_errors(tmp_path, synthetic_file, monkeypatch):
    import threading

    path, chunk = synthetic_file
    inline = [c.events for c in Aedat4Reader(path).chunks()]
    monkeypatch.setattr(reader_module, "_PREFETCH_MIN_BYTES", 0)
    before = threading.active_count()
    ahead = [c.events for c in Aedat4Reader(path).chunks()]
    assert Events.concatenate(ahead, 346, 260) == Events.concatenate(inline, 346, 260) == chunk.events
    data = path.read_bytes()
    cut = tmp_path / "cut.aedat4"
    cut.write_bytes(data[: len(data) // 2])
    monkeypatch.setattr(reader_module, "_PREFETCH_MIN_BYTES", 1 << 40)
    with pytest.raises(FormatError) as inline_err:
        _stream(cut)
    monkeypatch.setattr(reader_module, "_PREFETCH_MIN_BYTES", 0)
    with pytest.raises(FormatError) as ahead_err:
        _stream(cut)
    assert str(ahead_err.value) == str(inline_err.value)
    # leaving the stream early stops the worker
    it = Aedat4Reader(path).chunks()
    next(it)
    it.close()
    assert threading.active_count() == before


def test_stream_selection(synthetic_file):
    path, chunk = synthetic_file
    with Aedat4Reader(path, streams=("events",)) as r:
        got = r.read_all()
        assert r.info.streams == ["events", "frames", "imu", "triggers"]  # what the file has
    assert got.events == chunk.events and got.frames is None and got.imu is None and got.triggers is None
    got = Aedat4Reader(path, streams=("imu",)).read_all()
    assert len(got.events) == 0 and np.array_equal(got.imu.t, chunk.imu.t)
    with pytest.raises(ConfigError, match="unknown AEDAT4 stream"):
        Aedat4Reader(path, streams=("poses",))


@pytest.mark.parametrize("compression", ["lz4", "zstd"])
def test_parallel_decompression_keeps_order_and_errors(tmp_path, monkeypatch, compression):
    chunk = _synthetic(n=60000)
    path = _write(tmp_path / f"par_{compression}.aedat4", chunk, compression=compression, packet_events=500)
    monkeypatch.setattr(reader_module, "_PREFETCH_MIN_BYTES", 0)
    monkeypatch.setattr(reader_module.os, "cpu_count", lambda: 8)  # four decode threads
    got = _read_all(path)
    assert got.events == chunk.events and np.array_equal(got.imu.t, chunk.imu.t)
    data = bytearray(path.read_bytes())
    # break a packet in the middle: everything before it arrives, then its error
    offsets = [int(o) for c in Aedat4Reader(path).chunks() for o in c.extra["packet_offsets"]]
    bad_at = offsets[len(offsets) // 2]
    data[bad_at + 8 : bad_at + 12] = b"\0\0\0\0"
    bad = tmp_path / "bad.aedat4"
    bad.write_bytes(bytes(data))
    seen = []
    with pytest.raises(FormatError) as e:
        for c in Aedat4Reader(bad).chunks():
            seen.append(c.events)
    assert e.value.offset == bad_at
    ev = Events.concatenate(seen, 346, 260)
    assert ev == chunk.events[: len(ev)] and len(ev) >= 500 * (len(offsets) // 2) - 500


def test_inconsistent_data_table_is_not_trusted(tmp_path, synthetic_file):
    path, chunk = synthetic_file
    ev = chunk.events
    # a valid table whose entries point outside this file's packets
    from evsort.inspection.io.aedat4._codec import Compressor
    from evsort.inspection.io.aedat4._schema import DATA_TABLE_DTYPE, encode_data_table

    entries = np.zeros(1, DATA_TABLE_DTYPE)
    entries["byte_offset"], entries["num_elements"] = 10**9, 5
    data = path.read_bytes()
    with Aedat4Reader(path) as r:
        table_at = r._table_position
    bad = tmp_path / "table.aedat4"
    bad.write_bytes(data[:table_at] + Compressor(1)(encode_data_table(entries)))
    with Aedat4Reader(bad) as r:
        assert r.info.event_count is None and "inconsistent" in r.info.metadata["data_table"]
        assert r.read_all().events == ev


def test_the_one_call_table_sum_equals_the_checked_one():
    """The data table decompressed and summed in one kernel call gives what decompressing and then
    summing gives; a table too long for its scratch buffer, or a broken frame, is left to that way."""
    from evsort.inspection.io.aedat4._codec import Compressor, decompress_lz4_checked
    from evsort.inspection.io.aedat4._schema import (
        _TABLE_SCRATCH_BYTES,
        DATA_TABLE_DTYPE,
        data_table_totals,
        encode_data_table,
        lz4_data_table_totals,
    )

    rng = np.random.default_rng(3)
    ids = np.array([0, 1, 2, 5], np.int64)
    first, last = 100, 10**6
    for n in (0, 1, 7, 3000, 12000):
        e = np.zeros(n, DATA_TABLE_DTYPE)
        e["stream_id"] = rng.choice([0, 1, 2], n)
        # a few entries outside the packets: the answer is "not consistent", the same both ways
        e["byte_offset"] = rng.integers(first, last + (n > 3000) * 10, n)
        e["num_elements"] = rng.integers(0, 5000, n)
        e["t_start"] = rng.integers(0, 10**9, n)
        e["t_end"] = e["t_start"] + rng.integers(0, 10**4, n)
        raw = bytes(Compressor(1)(encode_data_table(e)))
        want = data_table_totals(decompress_lz4_checked(raw), ids, first, last)
        got = lz4_data_table_totals(raw, ids, first, last)
        if 48 * n + 64 > _TABLE_SCRATCH_BYTES:
            assert got is None
            continue
        assert got[0] == want[0] and all(np.array_equal(a, b) for a, b in zip(got[1:], want[1:]))
        assert want[0] == (n <= 3000) and (n == 0 or want[2].sum() == e["num_elements"].sum() or not want[0])
    short = encode_data_table(np.zeros(3, DATA_TABLE_DTYPE))
    good = bytes(Compressor(1)(short))
    for broken in (good[:-3], good[:6], b"\x04\x22\x4d\x18" + bytes(20), good + b"x"):
        assert lz4_data_table_totals(broken, ids, 0, 10) is None
    # a frame that decompresses to something other than a table: also the checked way's to describe
    assert lz4_data_table_totals(bytes(Compressor(1)(b"not a table at all")), ids, 0, 10) is None
    # and the thread's decoder works on after every failure
    assert lz4_data_table_totals(good, ids, 0, 10)[0] is True


def test_dv_processing_reads_colour_frames(tmp_path):
    rng = np.random.default_rng(5)
    images = rng.integers(0, 256, (2, 12, 10, 3), dtype=np.uint8)
    path = tmp_path / "bgr.aedat4"
    with Aedat4Writer(path, 10, 12) as w:
        w.write(
            RecordingChunk(
                Events([1, 2], [1, 2], [3, 4], [1, -1], 10, 12),
                frames=Frames(np.array([5, 9]), images, np.array([2, 3])),
            )
        )
    ref = _dv_read(path)
    assert [f[0] for f in ref["frames"]] == [5, 9] and [f[1] for f in ref["frames"]] == [2, 3]
    assert all(np.array_equal(img, want) for (_, _, img), want in zip(ref["frames"], images))


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="counts descriptors through /proc (Linux)")
def test_the_header_handle_is_taken_over_by_the_first_stream_and_always_released(synthetic_file):
    path, chunk = synthetic_file
    gc.collect()
    before = _open_fds()
    r = Aedat4Reader(path)
    assert _open_fds() == before + 1  # the handle the header was read with, kept for the first stream
    a, b = r.chunks(), r.chunks()
    first = next(a)  # the first stream takes it over...
    second = next(b)  # ...the second one opens its own
    assert first.events == second.events
    rest_a = [first] + list(a)
    rest_b = [second] + list(b)
    assert Events.concatenate([c.events for c in rest_a], 346, 260) == chunk.events
    assert Events.concatenate([c.events for c in rest_b], 346, 260) == chunk.events
    assert _open_fds() == before  # both streams closed theirs at the end
    assert len(r.read_all().events) == len(chunk.events)  # and streaming again works
    r.close()
    # never streamed: close() releases the handle, and so does dropping the reader
    Aedat4Reader(path).close()
    assert _open_fds() == before
    Aedat4Reader(path)
    gc.collect()
    assert _open_fds() == before
    with pytest.raises(FormatError):
        Aedat4Reader(path.with_name("missing.aedat4"))
    bad = path.with_name("bad.aedat4")
    bad.write_bytes(path.read_bytes()[:40])
    with pytest.raises(FormatError):
        Aedat4Reader(bad)  # an error while opening releases it too
    gc.collect()
    assert _open_fds() == before
