"""Seek points of Prophesee RAW (EVT 2.0, EVT 3.0) and DAT files: resuming at any of them gives the full decode."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.events import Events
from evsort.inspection.io import open_recording
from evsort.inspection.io.raw_writer import write_raw
from evsort.inspection.seek_index import SeekIndex


def _events(seed: int, n: int, span_us: int, width=640, height=480):
    """Sorted events with runs of neighbouring pixels at one time and row (EVT 3.0 writes those as vectors)."""
    rng = np.random.default_rng(seed)
    m = n // 4
    t0 = np.sort(rng.integers(0, span_us, m))
    run = rng.integers(1, 8, m)  # 1..7 events per run
    t = np.repeat(t0, run)
    y = np.repeat(rng.integers(0, height, m), run)
    x0 = np.repeat(rng.integers(0, width - 8, m), run)
    x = x0 + np.concatenate([np.arange(k) for k in run])
    p = np.repeat(rng.choice([-1, 1], m), run)
    # lone events in between: rows change often, so the row a seek point carries matters
    order = np.lexsort((x, y, t))  # the order a sensor emits them in; time first
    return t[order], x[order], y[order], p[order]


def _read(reader):
    parts = []
    for c in reader.chunks():
        parts.append(np.column_stack([c.events.t, c.events.x, c.events.y, c.events.p]))
    return np.concatenate(parts) if parts else np.zeros((0, 4), np.int64)


@pytest.mark.parametrize("encoding", ["evt2", "evt3"])
def test_resuming_at_every_seek_point_gives_the_full_decode_from_there(tmp_path, encoding):
    # 40 s crosses two EVT 3.0 loops of the 24-bit time base (16.8 s each)
    t, x, y, p = _events(3, 400_000, 40_000_000)
    path = tmp_path / f"rec_{encoding}.raw"
    write_raw(path, encoding, Events(t, x, y, p, 640, 480))
    with open_recording(path) as reader:
        assert reader.format == encoding
        index = SeekIndex(spacing_us=1)  # keep every point the reader hands on
        full = []
        for c in reader.chunks():
            index.add_from_chunk(reader, c)
            full.append(np.column_stack([c.events.t, c.events.x, c.events.y, c.events.p]))
        full = np.concatenate(full)
    assert len(full) == len(t) and np.array_equal(full[:, 0], t)
    pts_t, pts_token = index.points()
    assert len(pts_t) >= 5  # about one per decoded chunk
    if encoding == "evt3":
        assert (pts_token >> 36).max() > 0  # a point past a loop of the time base carries it
    for pt, tok in zip(pts_t.tolist(), pts_token.tolist()):
        with open_recording(path) as reader:
            reader.resume_at(tok)
            got = _read(reader)
        expected = full[full[:, 0] >= pt]
        assert np.array_equal(got, expected), (pt, tok)


@pytest.mark.parametrize("encoding", ["evt2", "evt3"])
def test_a_seek_token_outside_the_data_is_refused(tmp_path, encoding):
    from evsort.inspection.errors import FormatError

    t, x, y, p = _events(1, 2000, 100_000)
    path = tmp_path / "r.raw"
    write_raw(path, encoding, Events(t, x, y, p, 640, 480))
    with open_recording(path) as reader:
        with pytest.raises(FormatError, match="outside"):
            reader.resume_at(10**9)


def test_dat_seek_points_across_the_32_bit_wrap_give_the_full_decode(tmp_path):
    from evsort.inspection.io import dat

    # 2.5 wraps of the 32-bit µs counter (71.6 min each), 200 k events
    n = 200_000
    rng = np.random.default_rng(5)
    t = np.sort(rng.integers(0, int(2.5 * (1 << 32)), n))
    x, y, p = rng.integers(0, 640, n), rng.integers(0, 480, n), rng.integers(0, 2, n)
    rec = np.empty((n, 2), "<u4")
    rec[:, 0] = t & 0xFFFFFFFF
    rec[:, 1] = x | (y << 14) | (p << 28)
    path = tmp_path / "e.dat"
    path.write_bytes(b"% Data file containing EventCD events.\n% Version 2\n% Width 640\n% Height 480\n"
                     + bytes([0x0C, 8]) + rec.tobytes())
    with open_recording(path) as reader:
        reader.chunk_events = 50_000  # several chunks, each with its points
        index = SeekIndex(spacing_us=1)
        full = []
        for c in reader.chunks():
            index.add_from_chunk(reader, c)
            full.append(np.column_stack([c.events.t, c.events.x, c.events.y, c.events.p]))
        full = np.concatenate(full)
    assert np.array_equal(full[:, 0], t)
    pts_t, pts_token = index.points()
    assert len(pts_t) == 4 * 2  # 4 chunks of 50 000 records, a point every SEEK_POINT_RECORDS in each
    assert dat.SEEK_POINT_RECORDS == 32_768
    assert (pts_token >> 40).max() == 2  # points after both wraps carry them
    for pt, tok in zip(pts_t.tolist(), pts_token.tolist()):
        with open_recording(path) as reader:
            reader.resume_at(tok)
            got = _read(reader)
        assert np.array_equal(got, full[full[:, 0] >= pt]), (pt, tok)
    from evsort.inspection.errors import FormatError

    with open_recording(path) as reader, pytest.raises(FormatError, match="outside"):
        reader.resume_at(n)
