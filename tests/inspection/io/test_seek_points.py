"""Seek points of text, NumPy, Prophesee HDF5, AEDAT 2.0/3.x, rosbag2, ATIS .bin and Event Stream recordings:
resuming at any point gives exactly the full decode's events from its time on."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.events import Events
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


def _open(path, chunk: int, **settings):
    """The recording with chunks of ``chunk`` events (records for AEDAT 2.0), so that it has several."""
    reader = open_recording(path)
    for name in ("chunk_events", "chunk_records"):
        if hasattr(reader, name):
            setattr(reader, name, chunk)
    for name, value in settings.items():
        setattr(reader, name, value)
    return reader


def check_every_point(path, min_points: int, chunk: int, **settings) -> SeekIndex:
    """Read ``path`` once, gathering its seek points; resume at each: the events from there are the full decode's.

    ``settings`` are reader attributes set on every reader (e.g. a closer point spacing for a small real file).
    """
    with _open(path, chunk, **settings) as reader:
        index = SeekIndex.for_reader(reader, spacing_us=1)  # keep every point
        full = []
        for c in reader.chunks():
            index.add_from_chunk(reader, c)
            full.append(np.column_stack([c.events.t, c.events.x, c.events.y, c.events.p]))
        full = np.concatenate(full)
    pts_t, pts_token = index.points()
    assert len(pts_t) >= min_points
    for pt, tok in zip(pts_t.tolist(), pts_token.tolist()):
        with _open(path, chunk, **settings) as reader:
            reader.resume_at(tok)
            got = _columns(reader)
        assert np.array_equal(got, full[full[:, 0] >= pt]), (pt, tok)
    with _open(path, chunk, **settings) as reader, pytest.raises(FormatError, match="outside"):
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


def test_prophesee_hdf5_points_are_records(tmp_path):
    h5py = pytest.importorskip("h5py")
    t, x, y, p = _events(3)
    path = tmp_path / "cd.hdf5"
    with h5py.File(path, "w") as f:
        f.attrs["geometry"] = "240x180"
        cd = np.zeros(N, [("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
        cd["t"], cd["x"], cd["y"], cd["p"] = t, x, y, (p > 0)
        f.create_dataset("CD/events", data=cd)
        trig = np.zeros(3, [("p", "<i2"), ("t", "<i8"), ("id", "<i2")])
        trig["t"] = [5, t[N // 2], t[-1]]
        f.create_dataset("EXT_TRIGGER/events", data=trig)
    index = check_every_point(path, 5, chunk=15_000)
    pt, tok = index.point_before(int(t[N // 2]) + 1)
    with _open(path, 15_000) as reader:
        assert reader.format == "prophesee_hdf5"
        reader.resume_at(tok)
        got = np.concatenate([c.triggers.t for c in reader.chunks() if c.triggers is not None])
    assert got.tolist() == [v for v in [5, int(t[N // 2]), int(t[-1])] if v >= pt]


DAVIS_HEADER = b"#!AER-DAT2.0\r\n# AEChip: eu.seebetter.ini.chips.davis.DAVIS240C\r\n"


def test_aedat2_points_across_the_32_bit_wrap_between_imu_samples(tmp_path):
    n = 60_000
    rng = np.random.default_rng(4)
    t = np.sort(rng.integers((1 << 32) - 2_000_000, (1 << 32) + 3_000_000, n))  # wraps in the middle
    t[3000:3300] = t[3000]
    t = np.sort(t)
    rx, ry, on = rng.integers(0, 240, n), rng.integers(0, 180, n), rng.integers(0, 2, n)
    addr = (ry << 22) | (rx << 12) | (on << 11)
    rec = np.column_stack([addr, t & 0xFFFFFFFF]).astype(np.int64)
    # an IMU sample (7 records of one time) every 500 events
    parts = []
    for a in range(0, n, 500):
        parts.append(rec[a:a + 500])
        ti = int(t[min(a + 499, n - 1)]) & 0xFFFFFFFF
        parts.append(np.array([[0x80000C00 | (k << 28) | (7 << 12), ti] for k in range(7)], np.int64))
    path = tmp_path / "davis.aedat"
    path.write_bytes(DAVIS_HEADER + np.concatenate(parts).astype(">u4").tobytes())
    index = check_every_point(path, 6, chunk=9_000)
    _, tokens = index.points()
    assert (tokens >> 40).max() == 1 and (tokens >> 40).min() == 0  # points before and after the wrap


def _aedat3_polarity(t, x, y, on) -> bytes:
    ovf = int(t[0]) >> 31
    assert int(t[-1]) >> 31 == ovf
    data = (x.astype(np.int64) << 17) | (y << 2) | (on << 1) | 1
    body = np.column_stack([data, t & 0x7FFFFFFF]).astype("<u4").tobytes()
    return struct.pack("<hhiiiiii", 1, 1, 8, 4, ovf, len(t), len(t), len(t)) + body


def test_aedat3_points_are_polarity_packets(tmp_path):
    t, x, y, p = _events(5, 50_000)
    t = t + (1 << 31) - 2_000_000  # the overflow counter steps inside the recording
    on = (p > 0).astype(np.int64)
    cuts = list(range(0, 50_000, 700))
    cuts = sorted(set(cuts) | {int(np.searchsorted(t, 1 << 31))}) + [50_000]
    body = b""
    for a, b in zip(cuts[:-1], cuts[1:]):
        body += _aedat3_polarity(t[a:b], x[a:b], y[a:b], on[a:b])
        body += struct.pack("<hhiiiiii", 0, 1, 8, 4, int(t[b - 1]) >> 31, 1, 1, 1) + struct.pack(
            "<Ii", (2 << 1) | 1, int(t[b - 1]) & 0x7FFFFFFF)  # a trigger packet between them
    path = tmp_path / "rec.aedat"
    path.write_bytes(b"#!AER-DAT3.1\r\n#Source 1: DAVIS240C\r\n#!END-HEADER\r\n" + body)
    index = check_every_point(path, 30, chunk=4_000)
    _, tokens = index.points()
    assert all(path.read_bytes()[tok:tok + 2] == b"\x01\x00" for tok in tokens.tolist())  # polarity packet headers


def _libcaer(t, x, y, on) -> bytes:
    data = (x.astype(np.int64) << 17) | (y << 2) | (on << 1)
    return np.column_stack([data, t]).astype("<u4").tobytes()


def test_rosbag2_libcaer_points_are_messages(tmp_path, rosbag):
    t, x, y, p = _events(6, 30_000)
    on = (p > 0).astype(np.int64)
    blobs = [rosbag.packet("libcaer", _libcaer(t[a:a + 300], x[a:a + 300], y[a:a + 300], on[a:a + 300]),
                           240, 180, time_base=0) for a in range(0, 30_000, 300)]
    path = tmp_path / "caer.db3"
    rosbag.write(path, blobs)
    index = check_every_point(path, 50, chunk=5_000)
    assert index.source == "reading"


def test_rosbag2_evt3_points_restart_the_decoder_inside_messages(tmp_path, rosbag):
    from evsort.inspection.io.raw_writer import write_raw

    # runs of neighbouring pixels at one time and row, which EVT 3.0 writes as vectors after a vector base
    rng = np.random.default_rng(7)
    m = 15_000
    run = rng.integers(1, 8, m)
    t = np.repeat(np.sort(rng.integers(0, 20_000_000, m)), run)
    y = np.repeat(rng.integers(0, 180, m), run)
    x = np.repeat(rng.integers(0, 232, m), run) + np.concatenate([np.arange(k) for k in run])
    p = np.repeat(rng.choice([-1, 1], m), run)
    order = np.lexsort((x, y, t))
    t, x, y, p = t[order], x[order], y[order], p[order]
    raw = tmp_path / "r.raw"
    write_raw(raw, "evt3", Events(t, x, y, p, 240, 180))
    with open_recording(raw) as r:
        words = np.frombuffer(raw.read_bytes()[r.data_offset:], "<u2")
    # messages cut at arbitrary words: the decoder state (time high, row, vector base) crosses them
    cuts = np.unique(np.concatenate([[0], np.random.default_rng(1).integers(1, len(words), 200), [len(words)]]))
    path = tmp_path / "evt3.db3"
    rosbag.write(path, [rosbag.packet("evt3", words[a:b].tobytes(), 240, 180) for a, b in zip(cuts[:-1], cuts[1:])])
    index = check_every_point(path, 50, chunk=10_000)
    _, tokens = index.points()
    assert ((tokens >> 24) & 0xFFF).max() > 0  # restart words inside messages, not only at their start


def _wide_events(seed: int, n: int, span_us: int, width=240, height=180) -> Events:
    t, x, y, p = _events(seed, n, span_us, width, height)
    return Events(t, x.astype(np.uint16), y.astype(np.uint16), p.astype(np.int8), width, height)


def test_atis_bin_points_restore_the_overflow_markers_before_them(tmp_path):
    from evsort.inspection.io.atis_bin import OVERFLOW_STEP_US, RAW_T_LIMIT, encode_bin
    from evsort.inspection.io.seek_points import RECORD_TOKEN_BITS

    ev = _wide_events(8, 120_000, 40_000_000)  # 40 s: past the 23-bit field, so markers lie between the events
    path = tmp_path / "long.bin"
    path.write_bytes(encode_bin(ev))
    n_markers = path.stat().st_size // 5 - len(ev)
    assert n_markers == (int(ev.t[-1]) - RAW_T_LIMIT) // OVERFLOW_STEP_US + 1
    with open_recording(path) as reader:
        assert np.array_equal(reader.read_all().events.t, ev.t)
    index = check_every_point(path, 8, chunk=9_000, seek_point_events=4_000)
    pts_t, tokens = index.points()
    markers = tokens >> RECORD_TOKEN_BITS
    assert markers.max() > 0 and markers.min() == 0
    # a point's markers are those before its record: the raw 23-bit time there is its time less their offset
    raw = pts_t - markers * OVERFLOW_STEP_US
    assert np.all((raw >= 0) & (raw < RAW_T_LIMIT))


@pytest.mark.parametrize("name", ["nmnist_tonic_sample.bin", "ncaltech101_faces_easy_0001.bin"])
def test_atis_bin_points_of_real_files(real, name):
    index = check_every_point(real(f"atis_bin/{name}"), 4, chunk=1_500, seek_point_events=500)
    assert index.source == "reading"


def _event_stream_with_exposures(tmp_path, ev: Events) -> tuple:
    """An ATIS Event Stream of ``ev`` where every 7th event is a threshold crossing (skipped by the reader)."""
    from evsort.inspection.io.event_stream import encode_event_stream

    path = tmp_path / "atis.es"
    data = bytearray(encode_event_stream(ev, atis=True))
    path.write_bytes(bytes(data))
    with open_recording(path) as reader:
        first_bytes = np.concatenate([c.extra["offsets"] for c in reader.chunks()])
    for o in first_bytes[::7].tolist():
        data[o] |= 1  # is_tc
    path.write_bytes(bytes(data))
    return path, first_bytes


@pytest.mark.parametrize("atis", [False, True], ids=["dvs", "atis"])
def test_event_stream_points_restart_at_an_event_byte_with_its_time_base(tmp_path, atis):
    from evsort.inspection.io.event_stream import SEEK_SLACK_BYTES, SEEK_WINDOW_BYTES, encode_event_stream, token_place

    # long gaps (overflow bytes) and bursts of one time (a point may not fall inside one)
    ev = _wide_events(9, 60_000, 90_000_000)
    if atis:
        path, first_bytes = _event_stream_with_exposures(tmp_path, ev)
    else:
        path = tmp_path / "dvs.es"
        path.write_bytes(encode_event_stream(ev))
        with open_recording(path) as reader:
            assert np.array_equal(reader.read_all().events.t, ev.t)
            first_bytes = np.concatenate([c.extra["offsets"] for c in reader.chunks()])
    index = check_every_point(path, 50, chunk=7_000)
    _, tokens = index.points()
    places = np.array([token_place(tok) for tok in tokens.tolist()])
    assert np.all(places[:, 0] % SEEK_WINDOW_BYTES < SEEK_SLACK_BYTES)
    assert np.isin(places[:, 0], first_bytes).all()  # each is where an event begins
    assert places[:, 1].max() > 60_000_000  # time bases far past what the byte offsets alone could say


def test_event_stream_points_of_the_real_file(real):
    path = real("es/atis_cropped_30x32_cpphots_trcl0.es")
    index = check_every_point(path, 2, chunk=500)
    assert index.source == "reading"
