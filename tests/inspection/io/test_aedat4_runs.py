"""The AEDAT4 reader's two ways through a file agree: packets decoded in runs by
kernels (:mod:`evsort.inspection.io.aedat4.fastpath._event_runs`, LZ4 through liblz4 directly)
and packets one at a time in Python (python-lz4) — on real and synthetic files,
across chunk, block and slab boundaries, and on damaged files."""

from __future__ import annotations

import lz4.frame
import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.events import Events, Frames, Imu, RecordingChunk, Triggers
from evsort.inspection.io._columns import ColumnPool
from evsort.inspection.io.aedat4 import Aedat4Reader, Aedat4Writer, _lz4frame
from evsort.inspection.io.aedat4 import reader as reader_module
from evsort.inspection.io.aedat4.fastpath import events as events_module

pytestmark = pytest.mark.skipif(not _lz4frame.available(), reason="liblz4's frame API is not reachable")

REAL = ["aedat4/dvxplorer_320x240_tonic_sample.aedat4", "aedat4/davis346_trimmed_eventvisionlib_sample.aedat4"]


def _recording(n=30000, width=346, height=260, seed=3) -> RecordingChunk:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 3_000_000, n)).astype(np.int64) + 1_700_000_000_000_000
    ev = Events(
        t, rng.integers(0, width, n), rng.integers(0, height, n), np.where(rng.random(n) < 0.5, 1, -1), width, height
    )
    frames = Frames(
        t[[0, n // 3, n - 1]], rng.integers(0, 256, (3, height, width), dtype=np.uint8), np.array([500, 1000, 2000])
    )
    k = 40
    imu = Imu(
        np.linspace(t[0], t[-1], k).astype(np.int64),
        rng.normal(size=(k, 3)),
        rng.normal(size=(k, 3)),
        rng.normal(30, 1, k).astype(np.float32),
    )
    return RecordingChunk(ev, frames, imu, Triggers(t[[10, 20, 30]], np.array([1, 2, 6])))


def _write(path, chunk: RecordingChunk, compression="lz4", packet_events=1500):
    with Aedat4Writer(
        path, chunk.events.width, chunk.events.height, compression=compression, packet_events=packet_events
    ) as w:
        third = len(chunk.events) // 3
        w.write(chunk.events[:third])
        w.write(RecordingChunk(chunk.events[third : 2 * third], chunk.frames, chunk.imu, chunk.triggers))
        w.write(chunk.events[2 * third :])
    return path


def _chunks(path, runs: bool, monkeypatch, **kw):
    with monkeypatch.context() as m:
        if not runs:
            m.setattr(Aedat4Reader, "_runs_possible", lambda self: False)
        r = Aedat4Reader(path, **kw)
        assert r._runs_possible() is runs
        return list(r.chunks())


def _same(a: list[RecordingChunk], b: list[RecordingChunk]) -> None:
    assert len(a) == len(b)
    for ca, cb in zip(a, b):
        assert ca.events == cb.events
        for key in ("packet_offsets", "packet_starts"):
            assert np.array_equal(ca.extra[key], cb.extra[key])
        assert ca.extra["byte_offset"] == cb.extra["byte_offset"]
        for side in ("frames", "imu", "triggers"):
            sa, sb = getattr(ca, side), getattr(cb, side)
            assert (sa is None) == (sb is None), side
            if sa is not None:
                assert np.array_equal(sa.t, sb.t)
        if ca.frames is not None:
            assert np.array_equal(ca.frames.images, cb.frames.images)


@pytest.mark.parametrize("rel", REAL)
def test_real_files_read_the_same_both_ways(real, rel, monkeypatch):
    path = real(rel)
    _same(_chunks(path, True, monkeypatch), _chunks(path, False, monkeypatch))


@pytest.mark.parametrize("compression", ["lz4", "lz4_high", "none"])
def test_synthetic_with_every_stream_both_ways(tmp_path, compression, monkeypatch):
    chunk = _recording()
    path = _write(tmp_path / f"{compression}.aedat4", chunk, compression)
    runs = _chunks(path, True, monkeypatch)
    _same(runs, _chunks(path, False, monkeypatch))
    assert Events.concatenate([c.events for c in runs], 346, 260) == chunk.events
    assert sum(len(c.frames.t) for c in runs if c.frames is not None) == 3


def test_boundaries_of_chunks_blocks_slabs_and_records(tmp_path, monkeypatch):
    """Tiny chunks, file blocks, slabs and record arrays: every resume path runs."""
    chunk = _recording(n=40000)
    path = _write(tmp_path / "small_parts.aedat4", chunk, packet_events=700)
    want = _chunks(path, False, monkeypatch)
    monkeypatch.setattr(reader_module, "CHUNK_EVENTS", 1000)  # chunks end inside packets
    monkeypatch.setattr(events_module, "_RUN_BLOCK_BYTES", 3000)  # packets straddle blocks; longer ones grow it
    monkeypatch.setattr(events_module, "_RUN_SLAB_BYTES", 5000)  # slabs hold one packet; bigger ones grow
    monkeypatch.setattr(events_module, "_RUN_SLAB_ENTRIES", 3)
    monkeypatch.setattr(events_module, "_RUN_RECORDS", 2)
    got = _chunks(path, True, monkeypatch)
    assert max(len(c.events) for c in got) <= 1000
    assert Events.concatenate([c.events for c in got], 346, 260) == chunk.events
    small = _chunks(path, False, monkeypatch)  # the same bounds packet by packet
    _same(got, small)
    assert sum(len(c.events) for c in want) == len(chunk.events)


def test_only_some_streams(tmp_path, monkeypatch):
    chunk = _recording()
    path = _write(tmp_path / "s.aedat4", chunk)
    for streams in (("events",), ("imu",), ("frames", "triggers")):
        _same(_chunks(path, True, monkeypatch, streams=streams), _chunks(path, False, monkeypatch, streams=streams))


def _read_until_error(path, runs: bool, monkeypatch):
    got, err = [], None
    with monkeypatch.context() as m:
        if not runs:
            m.setattr(Aedat4Reader, "_runs_possible", lambda self: False)
        try:
            for c in Aedat4Reader(path).chunks():
                got.append(c.events)
        except FormatError as e:
            err = e
    n = sum(len(e) for e in got)
    return n, err


def test_damaged_files_fail_alike(tmp_path, monkeypatch):
    """Cuts and flipped bytes: the same events come first, then the same kind of error at the same packet."""
    chunk = _recording(n=20000)
    data = _write(tmp_path / "good.aedat4", chunk, packet_events=2000).read_bytes()
    rng = np.random.default_rng(0)
    cases = [data[:cut] for cut in rng.integers(200, len(data), 12)]
    for pos in rng.integers(300, len(data) - 400, 24):
        b = bytearray(data)
        b[pos] ^= 0xFF
        cases.append(bytes(b))
    for i, blob in enumerate(cases):
        p = tmp_path / f"bad{i}.aedat4"
        p.write_bytes(blob)
        try:
            Aedat4Reader(p)
        except FormatError:
            continue  # the header or table is what broke: both ways open files alike
        n_runs, e_runs = _read_until_error(p, True, monkeypatch)
        n_packets, e_packets = _read_until_error(p, False, monkeypatch)
        assert n_runs == n_packets, i
        assert (e_runs is None) == (e_packets is None), (i, e_runs, e_packets)
        if e_runs is not None:
            assert str(e_runs) == str(e_packets) and e_runs.offset == e_packets.offset, i


def test_unknown_stream_id_is_named(tmp_path, monkeypatch):
    chunk = _recording(n=5000)
    path = _write(tmp_path / "ids.aedat4", chunk)
    r = Aedat4Reader(path)
    data = bytearray(path.read_bytes())
    at = r._data_start
    data[at : at + 4] = (77).to_bytes(4, "little")
    path.write_bytes(bytes(data))
    with pytest.raises(FormatError, match="stream id 77") as e:
        list(Aedat4Reader(path).chunks())
    assert e.value.offset == at


# liblz4 directly -------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [dict(store_size=True), dict(store_size=False), dict(content_checksum=True),
                                dict(block_size=lz4.frame.BLOCKSIZE_MAX4MB, block_checksum=True),
                                dict(block_linked=False, store_size=False)])
@pytest.mark.parametrize("n", [0, 1, 1000, 300_000])
def test_frames_decompress_like_python_lz4(kw, n):
    raw = np.random.default_rng(n).integers(0, 6, n, dtype=np.uint8).tobytes()
    frame = lz4.frame.compress(raw, **kw)
    assert bytes(_lz4frame.decompress(frame)) == raw
    with pytest.raises(_lz4frame.LZ4FrameError, match="truncated|incomplete"):
        _lz4frame.decompress(frame[:-1])
    with pytest.raises(_lz4frame.LZ4FrameError, match="1 bytes follow"):
        _lz4frame.decompress(frame + b"\0")
    # a failed frame leaves nothing behind for the next one
    assert bytes(_lz4frame.decompress(frame)) == raw


def test_checksums_are_verified():
    raw = bytes(range(256)) * 4000
    frame = bytearray(lz4.frame.compress(raw, content_checksum=True))
    frame[-2] ^= 0x01
    with pytest.raises(_lz4frame.LZ4FrameError, match="checksum"):
        _lz4frame.decompress(bytes(frame))


def test_frame_into_reports_room_truncation_and_trailing_bytes():
    d = _lz4frame.FrameDecoder()
    raw = bytes(range(256)) * 400
    src = np.frombuffer(lz4.frame.compress(raw), np.uint8)
    dst = np.empty(len(raw) + (64 << 10), np.uint8)
    assert _lz4frame.frame_into(d.fn, d.ctx, src, dst, d.sizes, d.opts)[:2] == (_lz4frame.FRAME_OK, len(raw))
    assert bytes(dst[: len(raw)]) == raw
    assert _lz4frame.frame_into(d.fn, d.ctx, src, dst[:100], d.sizes, d.opts)[0] == _lz4frame.FRAME_NO_ROOM
    d.renew()
    assert _lz4frame.frame_into(d.fn, d.ctx, src[:-2], dst, d.sizes, d.opts)[0] == _lz4frame.FRAME_TRUNCATED
    d.renew()
    out = _lz4frame.frame_into(d.fn, d.ctx, np.concatenate([src, src[:3]]), dst, d.sizes, d.opts)
    assert out[0] == _lz4frame.FRAME_TRAILING and out[2] == 3


# column buffers ---------------------------------------------------------------------------
def test_column_pool_reuses_only_what_nobody_holds():
    pool = ColumnPool(max_sets=3, max_bytes=1 << 30)
    addr = pool.columns(1000)[0].ctypes.data  # handed out and dropped at once
    t = pool.columns(1000)[0]
    assert t.ctypes.data == addr  # reused
    chunk = Events(t[:10], *[c[:10] for c in pool.columns(10)[1:]], 10, 10)
    other = pool.columns(1000)[0]
    assert other.ctypes.data != addr  # in use (t is alive): never handed out twice
    del t, other
    assert pool.columns(1000)[0].ctypes.data != addr  # chunk's view of t keeps the set busy
    del chunk
    assert pool.columns(500)[0].ctypes.data in {addr} | {s.arrays[0].ctypes.data for s in pool._sets}
    held = memoryview(pool.columns(1000)[0])  # a memoryview counts as a holder too
    assert pool.columns(1000)[0].ctypes.data != np.frombuffer(held, np.int64).ctypes.data


def test_a_file_that_shrinks_while_read_is_an_error_not_a_crash(tmp_path, monkeypatch):
    """Windows of the file are mapped; a page the file no longer has would kill the process."""
    chunk = _recording(n=40000)
    path = _write(tmp_path / "shrinks.aedat4", chunk, packet_events=700)
    monkeypatch.setattr(events_module, "_RUN_BLOCK_BYTES", 20000)
    monkeypatch.setattr(events_module, "_RUN_SLAB_BYTES", 20000)  # a slab fills before the file is read
    monkeypatch.setattr(reader_module, "CHUNK_EVENTS", 2000)
    chunks = Aedat4Reader(path).chunks()
    first = next(chunks)
    assert len(first.events) > 0
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size // 2)
    with pytest.raises(FormatError, match="shrank"):
        for _ in chunks:
            pass


def test_an_absurd_content_size_is_a_corrupt_frame_not_an_allocation():
    frame = bytearray(lz4.frame.compress(bytes(1000), store_size=True))
    frame[13] = 0x01  # content size ~2^56 bytes (found by the fuzz test: a 1 TiB allocation)
    with pytest.raises(_lz4frame.LZ4FrameError, match="corrupt header"):
        _lz4frame.decompress(bytes(frame))
