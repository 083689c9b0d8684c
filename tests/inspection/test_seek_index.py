"""Seek points: from AEDAT4's data table, gathered while reading (HDF5), and a player that resumes at them."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.io import open_recording
from evsort.inspection.io.aedat4.writer import Aedat4Writer
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.playback import Playback
from evsort.inspection.seek_index import SeekIndex
from evsort.inspection.synthetic_recording import synthetic_chunks, write_synthetic

N_EVENTS = 400_000
RATE = 20_000.0  # 20 s of recording: long enough for hundreds of seek points, small enough to write fast


@pytest.fixture(scope="module")
def long_aedat4(tmp_path_factory):
    path = tmp_path_factory.mktemp("seek") / "long.aedat4"
    with Aedat4Writer(path, 64, 48, packet_events=4096) as w:
        for ev in synthetic_chunks(N_EVENTS, 64, 48, rate_hz=RATE, chunk_events=50_000):
            w.write(ev)
    return path


@pytest.fixture(scope="module")
def long_h5(tmp_path_factory):
    return write_synthetic(tmp_path_factory.mktemp("seek") / "long.h5", N_EVENTS, width=64, height=48, rate_hz=RATE)


@pytest.fixture(scope="module")
def long_text(tmp_path_factory):
    """The same kind of recording as UZH/RPG text: its points (line starts) come only while reading."""
    ev = open_recording(write_synthetic(tmp_path_factory.mktemp("seek") / "src.h5", N_EVENTS, width=64, height=48,
                                        rate_hz=RATE)).read_all().events
    path = tmp_path_factory.mktemp("seek") / "long.txt"
    sec, us = np.divmod(ev.t, 1_000_000)
    path.write_text("".join(f"{a}.{b:06d} {c} {d} {int(e > 0)}\n"
                            for a, b, c, d, e in zip(sec.tolist(), us.tolist(), ev.x.tolist(), ev.y.tolist(),
                                                     ev.p.tolist())))
    return path


@pytest.fixture(scope="module")
def long_npy(tmp_path_factory):
    """A structured .npy: its points come from a table of rows read up front."""
    ev = open_recording(write_synthetic(tmp_path_factory.mktemp("seek") / "src.h5", N_EVENTS, width=64, height=48,
                                        rate_hz=RATE)).read_all().events
    arr = np.zeros(len(ev), [("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "i1")])
    arr["t"], arr["x"], arr["y"], arr["p"] = ev.t, ev.x, ev.y, ev.p
    path = tmp_path_factory.mktemp("seek") / "long.npy"
    np.save(path, arr)
    return path


@pytest.fixture(scope="module")
def long_bin(tmp_path_factory):
    """An ATIS .bin (no table, 20 s: overflow markers between the events); points come while reading."""
    from evsort.inspection.io.atis_bin import encode_bin

    path = tmp_path_factory.mktemp("seek") / "long.bin"
    path.write_bytes(encode_bin(all_events(write_synthetic(path.with_suffix(".h5"), N_EVENTS, width=64, height=48,
                                                           rate_hz=RATE))))
    return path


@pytest.fixture(scope="module")
def long_es(tmp_path_factory):
    """An Event Stream (time deltas: a point needs the time base); points come while reading."""
    from evsort.inspection.io.event_stream import encode_event_stream

    path = tmp_path_factory.mktemp("seek") / "long.es"
    path.write_bytes(encode_event_stream(all_events(write_synthetic(path.with_suffix(".h5"), N_EVENTS, width=64,
                                                                    height=48, rate_hz=RATE))))
    return path


class NoPoints(SeekIndex):
    """An index that keeps nothing: the player decodes from the start, as it did before seek points."""

    def add(self, t, token):
        pass


def make(path, **kw):
    pipe = Pipeline.from_toml('[pipeline]\nname = "t"\npacket_us = 500\n[[stage]]\nuse = "refractory"\n')
    return Playback(lambda: open_recording(path), pipe, accumulation_us=5_000, lookahead_us=20_000, **kw)


def all_events(path):
    return open_recording(path).read_all().events


def test_point_before_is_strictly_earlier_and_points_are_thinned():
    idx = SeekIndex(spacing_us=100)
    idx.add(np.array([0, 10, 150, 260, 400]), np.array([0, 1, 2, 3, 4]))
    assert len(idx) == 4  # 10 shares the first 100 µs bin with 0
    assert idx.point_before(0) is None
    assert idx.point_before(150) == (0, 0)
    assert idx.point_before(151) == (150, 2)
    assert idx.point_before(10**9) == (400, 4)
    # the same points read again (scan and player read the same file) are not doubled
    idx.add(np.array([150, 260]), np.array([2, 3]))
    assert len(idx) == 4


def test_aedat4_index_comes_from_the_data_table(long_aedat4):
    reader = open_recording(long_aedat4)
    t, token = reader.packet_index()
    reader.close()
    # the writer cuts each 50k-event chunk into packets of 4096 events and a rest
    sizes = ([4096] * 12 + [50_000 - 12 * 4096]) * (N_EVENTS // 50_000)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    assert len(t) == len(sizes)  # one entry per event packet
    ev = all_events(long_aedat4)
    assert t[0] == ev.t[0] and np.all(np.diff(t) >= 0)
    # resuming at a packet streams exactly the events from that packet on
    j = len(t) // 2
    reader = open_recording(long_aedat4)
    reader.resume_at(int(token[j]))
    rest = np.concatenate([c.events.t for c in reader.chunks()])
    assert np.array_equal(rest, ev.t[starts[j]:])
    assert np.array_equal(t, ev.t[starts])
    idx = SeekIndex.for_reader(open_recording(long_aedat4))
    assert idx.source == "table" and idx.complete


def test_aedat4_resume_refuses_a_point_outside_the_packets(long_aedat4):
    from evsort.inspection.errors import FormatError

    reader = open_recording(long_aedat4)
    with pytest.raises(FormatError, match="outside the packets"):
        reader.resume_at(1)


@pytest.mark.parametrize("fixture", ["long_aedat4", "long_h5", "long_text", "long_npy", "long_bin", "long_es"])
def test_seek_to_the_end_resumes_near_it_and_shows_the_same_picture(fixture, request):
    path = request.getfixturevalue(fixture)
    ev = all_events(path)
    target = int(ev.t[-1]) - 30_000
    with_index = make(path)
    with_index.step()  # the player shows the start first (and learns the first event's time)
    if with_index.seek_index.source != "table":
        # no table: one forward read fills the index (the GUI's timeline scan does this in the background)
        reader = open_recording(path)
        for chunk in reader.chunks():
            with_index.seek_index.add_from_chunk(reader, chunk)
        reader.close()
    assert len(with_index.seek_index) > 10
    before = with_index.chunks_read
    with_index.seek(target)
    assert with_index.resumed_from is not None
    t_points, _ = with_index.seek_index.points()
    t_skip = target - 5_000 - 50_000  # less the accumulation and the stages' warm-up
    assert with_index.resumed_from[0] == t_points[t_points < t_skip][-1]  # the latest point before it
    assert with_index.chunks_read - before <= 2  # not the whole file again
    plain = make(path, seek_index=NoPoints())
    plain.step()
    plain.seek(target)
    assert plain.resumed_from is None
    assert with_index.t_display == plain.t_display == target
    on1, off1 = with_index.accumulator.counts()
    on2, off2 = plain.accumulator.counts()
    assert np.array_equal(on1, on2) and np.array_equal(off1, off2)
    assert with_index.raw_events_in_window() == plain.raw_events_in_window() > 0


def test_seeking_back_to_the_start_needs_no_point(long_aedat4):
    pb = make(long_aedat4)
    pb.seek(pb.t_first + 1_000_000)
    pb.seek(pb.t_first + 1_000)
    assert pb.resumed_from is None and pb.t_display == pb.t_first + 1_000


def test_a_stream_that_is_not_a_reader_plays_without_seek_points(long_h5):
    class Stream:  # chunks() and info only, like a network source
        def __init__(self):
            self._r = open_recording(long_h5)
            self.info = self._r.info

        def chunks(self):
            return self._r.chunks()

    pipe = Pipeline.from_toml('[pipeline]\nname = "t"\npacket_us = 500\n[[stage]]\nuse = "refractory"\n')
    pb = Playback(Stream, pipe, accumulation_us=5_000, lookahead_us=20_000)
    assert pb.seek_index.source == "none"
    pb.step()
    assert pb.seek(pb.t_first + 1_000_000) == pb.t_first + 1_000_000 and pb.resumed_from is None
