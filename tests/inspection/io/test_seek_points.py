"""Seek points of text, NumPy, Prophesee HDF5, AEDAT 2.0/3.x and rosbag2 recordings: resuming at any point
gives exactly the full decode's events from its time on."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.io import open_recording
from evsort.inspection.io.seek_points import SEEK_POINT_EVENTS, row_points
from evsort.inspection.seek_index import SeekIndex

N = 100_000


def _events(seed: int, n: int = N, span_us: int = 5_000_000, width=240, height=180):
    """Sorted events with many repeated times (a point must not fall between events of one time)."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, span_us, n))
    t[1000:1400] = t[1000]  # a burst of one time across a candidate row
    t = np.sort(t)
    return t, rng.integers(0, width, n), rng.integers(0, height, n), rng.choice([-1, 1], n)


def _columns(reader) -> np.ndarray:
    parts = [np.column_stack([c.events.t, c.events.x, c.events.y, c.events.p]) for c in reader.chunks()]
    return np.concatenate(parts) if parts else np.zeros((0, 4), np.int64)


def _open(path, chunk: int):
    """The recording with chunks of ``chunk`` events (records for AEDAT 2.0), so that it has several."""
    reader = open_recording(path)
    for name in ("chunk_events", "chunk_records"):
        if hasattr(reader, name):
            setattr(reader, name, chunk)
    return reader


def check_every_point(path, min_points: int, chunk: int) -> SeekIndex:
    """Read ``path`` once, gathering its seek points; resume at each: the events from there are the full decode's."""
    with _open(path, chunk) as reader:
        index = SeekIndex.for_reader(reader, spacing_us=1)  # keep every point
        full = []
        for c in reader.chunks():
            index.add_from_chunk(reader, c)
            full.append(np.column_stack([c.events.t, c.events.x, c.events.y, c.events.p]))
        full = np.concatenate(full)
    pts_t, pts_token = index.points()
    assert len(pts_t) >= min_points
    for pt, tok in zip(pts_t.tolist(), pts_token.tolist()):
        with _open(path, chunk) as reader:
            reader.resume_at(tok)
            got = _columns(reader)
        assert np.array_equal(got, full[full[:, 0] >= pt]), (pt, tok)
    with _open(path, chunk) as reader, pytest.raises(FormatError, match="outside"):
        reader.resume_at(10**15)
    return index


def test_row_points_start_at_the_first_event_of_their_time():
    t = np.array([5, 5, 6, 6, 6, 7, 9, 9])
    pts_t, k = row_points(t, None, every=3)
    assert pts_t.tolist() == [5, 6, 9] and k.tolist() == [0, 2, 6]
    # the chunk's first time continues the previous chunk's: no point there
    pts_t, k = row_points(t, 5, every=3)
    assert k.tolist() == [2, 6]
    assert len(row_points(np.array([3, 2]), None)[0]) == 0  # unsorted: none
    assert SEEK_POINT_EVENTS == 32_768


def test_text_points_are_line_starts(tmp_path):
    t, x, y, p = _events(1, 40_000)
    path = tmp_path / "events.txt"
    lines = [f"{a / 1e6:.6f} {b} {c} {int(d > 0)}" for a, b, c, d in zip(t, x, y, p)]
    lines.insert(5000, "# a comment line")
    lines.insert(9000, "")
    path.write_text("t x y p\n" + "\n".join(lines) + "\n")
    index = check_every_point(path, 4, chunk=7000)
    data = path.read_bytes()
    _, tokens = index.points()
    assert all(data[tok - 1] == ord("\n") for tok in tokens.tolist())  # each token is the start of a line
    # an error after a resume names its byte offset (line numbers from there are not known)
    text = path.read_text()
    cut = text.index("\n", int(tokens[-1]) + 1000) + 1  # a line start after the last point
    bad = text[:cut] + "1.0 2 3 4 5\n" + text[cut:]
    path.write_text(bad)
    from evsort.inspection.io.text import RpgTextReader

    with RpgTextReader(path, width=240, height=180, chunk_events=7000) as reader:  # no size scan: it would fail
        reader.resume_at(int(tokens[-1]))
        with pytest.raises(FormatError, match="byte") as e:
            _columns(reader)
    assert e.value.offset == bad.encode().index(b"1.0 2 3 4 5")


@pytest.mark.parametrize("kind", ["npy", "npz-array", "npz", "npz-compressed"])
def test_numpy_points(tmp_path, kind):
    t, x, y, p = _events(2)
    arr = np.zeros(N, [("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "i1")])
    arr["t"], arr["x"], arr["y"], arr["p"] = t, x, y, p
    trig_t = np.array([10, t[N // 2], t[-1]])
    side = dict(width=240, height=180, triggers_t=trig_t, triggers_kind=np.array([1, 2, 3]))
    if kind == "npy":
        path = tmp_path / "e.npy"
        np.save(path, arr)
    elif kind == "npz-array":
        path = tmp_path / "e.npz"
        np.savez(path, events=arr, **side)
    else:
        path = tmp_path / "e.npz"
        save = np.savez_compressed if kind == "npz-compressed" else np.savez
        save(path, t=t, x=x, y=y, p=p, **side)
    with _open(path, 20_000) as reader:
        table = reader.packet_index()
    # t/x/y/p members stream out of the archive: their points come while reading; arrays have a table
    streamed = kind in ("npz", "npz-compressed")
    assert (table is None) == streamed
    index = check_every_point(path, 3, chunk=20_000)
    assert index.source == ("reading" if streamed else "table")
    if kind != "npy":  # side streams resume at the point's time
        pt, tok = index.point_before(int(t[N // 2]) + 1)
        with _open(path, 20_000) as reader:
            reader.resume_at(tok)
            trig = [c.triggers for c in reader.chunks() if c.triggers is not None]
        assert np.concatenate([tr.t for tr in trig]).tolist() == [v for v in trig_t.tolist() if v >= pt]
