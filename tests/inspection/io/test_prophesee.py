"""Prophesee readers: RAW EVT 2.0 / EVT 3.0, DAT, Metavision HDF5.

Real sample files are cross-checked against faery and expelliarmus where
installed; synthetic files written with the bench module's encoder exercise
vectors, triggers, time wraps, block boundaries and bad input.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evsort.app.bench.prophesee import bench_prophesee, synthetic_events
from evsort.inspection.errors import FormatError
from evsort.inspection.events import Events, Triggers
from evsort.inspection.io import _prophesee_raw, detect_format, open_recording
from evsort.inspection.io.dat import DatReader
from evsort.inspection.io.evt3 import Evt3Reader
from evsort.inspection.io.raw_writer import raw_header, write_raw

REAL = [
    ("evt2/gen3_640x480_sparklers_cut.raw", "evt2", 640, 480, 521252),
    ("evt2/gen3_640x480_expelliarmus_evt2_sample.raw", "evt2", 640, 480, 539481),
    ("evt3/gen41_1280x720_expelliarmus_evt3_sample.raw", "evt3", 1280, 720, 219596),
    ("evt3/gen41_1280x720_pedestrians_cut_5000ev.raw", "evt3", 1280, 720, 5000),
    ("dat/atis_ncars_obj_004397_td.dat", "dat", 54, 61, 4407),
    ("dat/atis_ncars_tonic_sample.dat", "dat", 78, 42, 2009),
]


def read(path, **kw):
    with open_recording(path, **kw) as r:
        return r.read_all(), r


def faery_decode(path):
    evt = pytest.importorskip("faery.extension").evt
    parts = []
    with evt.Decoder(str(path), (1280, 720), None) as d:
        for packet in d:
            parts.append(packet["events"])
    return np.concatenate(parts)


def expelliarmus_decode(path, encoding):
    expelliarmus = pytest.importorskip("expelliarmus")
    return expelliarmus.Wizard(encoding=encoding).read(str(path))


def spec_evt3_time_base(words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference: per-event EVT 3.0 time, written from the word layout in plain Python.

    Returns ``(t per event, word index per event)``.
    """
    ts, idx = [], []
    th, tl, loops, bx = None, 0, 0, 0
    for i, w in enumerate(words.tolist()):
        ty, v = w >> 12, w & 0xFFF
        if ty == 8:
            if th is not None and v != th:
                loops += th - v >= 2048
                tl = 0
            th = v
        elif th is None:
            continue
        elif ty == 6:
            tl = v
        elif ty == 3:
            bx = v & 0x7FF
        t = (loops << 24) + (th << 12) + tl
        if ty == 2:
            ts.append(t)
            idx.append(i)
        elif ty in (4, 5):
            nbits = 12 if ty == 4 else 8
            for k in range(nbits):
                if v >> k & 1:
                    ts.append(t)
                    idx.append(i)
            bx += nbits
    return np.array(ts, np.int64), np.array(idx)


def raw_words(path, dtype):
    r = open_recording(path)
    return np.fromfile(path, dtype=dtype, offset=r.data_offset)


# real files ------------------------------------------------------------------------
@pytest.mark.real_data
@pytest.mark.parametrize("rel,fmt,width,height,count", REAL)
def test_real_file_count_size_format(real, rel, fmt, width, height, count):
    path = real(rel)
    assert detect_format(path) == fmt
    rec, r = read(path)
    assert len(rec.events) == count
    assert (r.info.width, r.info.height) == (width, height)
    assert r.info.format == fmt
    assert np.all(np.diff(rec.events.t) >= 0)


@pytest.mark.real_data
def test_real_raw_metadata(real):
    r = open_recording(real("evt3/gen41_1280x720_expelliarmus_evt3_sample.raw"))
    md = r.info.metadata
    assert md["serial"] == "00000307"
    assert md["plugin"] == "hal_plugin_gen41_evk3"
    assert md["date"] == "2020-09-25 07:48:29"
    assert md["sensor_size_source"].startswith("plugin")
    assert "triggers" in r.info.streams
    d = open_recording(real("dat/atis_ncars_tonic_sample.dat"))
    assert d.info.metadata["sensor_size_source"].startswith("scan")
    assert d.info.event_count == 2009


@pytest.mark.real_data
def test_pedestrians_first_event(real):
    rec, _ = read(real("evt3/gen41_1280x720_pedestrians_cut_5000ev.raw"))
    e = rec.events
    assert (int(e.t[0]), int(e.x[0]), int(e.y[0]), int(e.p[0])) == (5840504, 707, 297, -1)


@pytest.mark.real_data
@pytest.mark.parametrize(
    "rel", ["evt3/gen41_1280x720_pedestrians_cut_5000ev.raw", "evt3/gen41_1280x720_expelliarmus_evt3_sample.raw"]
)
def test_evt3_time_follows_the_spec(real, rel):
    path = real(rel)
    rec, _ = read(path)
    t_ref, _ = spec_evt3_time_base(raw_words(path, "<u2"))
    assert np.array_equal(rec.events.t, t_ref)


@pytest.mark.real_data
@pytest.mark.parametrize(
    "rel", ["evt3/gen41_1280x720_pedestrians_cut_5000ev.raw", "evt3/gen41_1280x720_expelliarmus_evt3_sample.raw"]
)
def test_evt3_pixels_equal_faery_and_expelliarmus(real, rel):
    path = real(rel)
    e = read(path)[0].events
    for peer in (faery_decode(path), expelliarmus_decode(path, "evt3")):
        assert np.array_equal(e.x, peer["x"])
        assert np.array_equal(e.y, peer["y"])
        assert np.array_equal(e.p > 0, peer["on"] if "on" in peer.dtype.names else peer["p"] > 0)


@pytest.mark.real_data
def test_evt3_timestamps_against_peers(real):
    """faery = spec on the pedestrians cut; on evt3_sample faery clamps and expelliarmus runs ahead."""
    ped = real("evt3/gen41_1280x720_pedestrians_cut_5000ev.raw")
    assert np.array_equal(read(ped)[0].events.t, faery_decode(ped)["t"].astype(np.int64))

    path = real("evt3/gen41_1280x720_expelliarmus_evt3_sample.raw")
    words = raw_words(path, "<u2")
    t = read(path)[0].events.t
    _, word_of_event = spec_evt3_time_base(words)
    # faery never lets time go back: it keeps the running maximum of the time base.
    ft = faery_decode(path)["t"].astype(np.int64)
    d = ft - t
    assert d.min() == 0 and 0 < d.max() <= 11
    # expelliarmus adds 4096 us every time TIME_LOW decreases, on top of the TIME_HIGH step.
    types, low = words >> 12, (words & 0xFFF).astype(np.int64)
    tl_pos = np.flatnonzero(types == 6)
    drops = np.zeros(len(words), np.int64)
    drops[tl_pos[1:][np.diff(low[tl_pos]) < 0]] = 1
    ahead = 4096 * np.cumsum(drops)[word_of_event]
    et = expelliarmus_decode(path, "evt3")["t"]
    assert np.array_equal(et, t + ahead)
    assert ahead[-1] == 11 * 4096


@pytest.mark.real_data
@pytest.mark.parametrize(
    "rel", ["evt2/gen3_640x480_sparklers_cut.raw", "evt2/gen3_640x480_expelliarmus_evt2_sample.raw"]
)
def test_evt2_equals_faery_and_expelliarmus(real, rel):
    path = real(rel)
    e = read(path)[0].events
    fa = faery_decode(path)
    ex = expelliarmus_decode(path, "evt2")
    for peer, pol in ((fa, fa["on"]), (ex, ex["p"] > 0)):
        assert np.array_equal(e.t, peer["t"].astype(np.int64))
        assert np.array_equal(e.x, peer["x"])
        assert np.array_equal(e.y, peer["y"])
        assert np.array_equal(e.p > 0, pol)


@pytest.mark.real_data
def test_dat_equals_expelliarmus_npy(real):
    e = read(real("dat/atis_ncars_obj_004397_td.dat"))[0].events
    ref = np.load(real("npy/expelliarmus_decoded_ncars_obj_004397.npy"))
    assert np.array_equal(e.t, ref["t"])
    assert np.array_equal(e.x, ref["x"])
    assert np.array_equal(e.y, ref["y"])
    assert np.array_equal(e.p > 0, ref["p"] > 0)


@pytest.mark.real_data
def test_real_files_stream_in_bounded_chunks(real):
    with open_recording(real("evt2/gen3_640x480_sparklers_cut.raw")) as r:
        chunks = list(r.chunks())
    assert len(chunks) > 1
    assert max(len(c.events) for c in chunks) <= _prophesee_raw.CHUNK_EVENTS
    offs = [c.extra["byte_offset"] for c in chunks]
    assert offs == sorted(offs) and offs[0] == r.data_offset


# synthetic round trips -------------------------------------------------------------
def _events_with_gaps(n=20000, seed=1):
    t, x, y, p = synthetic_events(n, 1280, 720, seed=seed)
    # jumps of many seconds: TIME_HIGH wraps (16.7 s for EVT 3.0), twice inside one gap
    t = t.copy()
    t[n // 3 :] += 40_000_000
    t[2 * n // 3 :] += 17_000_000
    return t, x, y, p


@pytest.mark.parametrize("encoding", ["evt2", "evt3"])
def test_round_trip_with_triggers_and_wraps(tmp_path, encoding):
    t, x, y, p = _events_with_gaps()
    tt = np.array([0, t[100], t[-1]], np.int64)
    tk = np.array([1, 6, 3])
    f = tmp_path / f"s.{encoding}.raw"
    write_raw(f, encoding, Events(t, x, y, p, 1280, 720), triggers=Triggers(tt, tk))
    assert detect_format(f) == encoding
    rec, r = read(f)
    assert rec.events == type(rec.events)(t, x, y, p, 1280, 720)
    assert np.array_equal(rec.triggers.t, tt) and np.array_equal(rec.triggers.kind, tk)
    assert r.info.metadata["sensor_size_source"] == "header"


def test_evt2_round_trip_across_34_bit_wrap(tmp_path):
    t = np.array([5, (1 << 34) - 3, (1 << 34) + 70, (3 << 34) + 1], np.int64)
    x = np.array([1, 2, 3, 4], np.uint16)
    f = tmp_path / "w.raw"
    write_raw(f, "evt2", Events(t, x, x, np.array([1, -1, 1, -1], np.int8), 640, 480))
    assert np.array_equal(read(f)[0].events.t, t)


@pytest.mark.parametrize("encoding", ["evt2", "evt3"])
def test_state_carries_across_tiny_blocks(tmp_path, monkeypatch, encoding):
    t, x, y, p = _events_with_gaps(3000, seed=2)
    f = tmp_path / "b.raw"
    write_raw(f, encoding, Events(t, x, y, p, 1280, 720))
    ref = read(f)[0].events
    monkeypatch.setattr(_prophesee_raw, "BLOCK_WORDS", 7)
    monkeypatch.setattr(_prophesee_raw, "CHUNK_EVENTS", 16)
    with open_recording(f) as r:
        chunks = [c.events for c in r.chunks()]
    assert max(len(c) for c in chunks) <= 16
    assert type(ref).concatenate(chunks) == ref


def test_evt3_vectors_and_non_cd_rows(tmp_path):
    # TIME_HIGH 1, TIME_LOW 5, ADDR_Y 10, VECT_BASE_X x=100 ON, VECT_12 bits 0,11, VECT_8 bit 1,
    # EM row (type 1) + ADDR_X (dropped), ADDR_Y 11, ADDR_X 7 OFF
    words = [0x8001, 0x6005, 0x000A, 0x3000 | 0x800 | 100, 0x4000 | 0x801, 0x5002, 0x1005, 0x2003, 0x000B, 0x2007]
    f = tmp_path / "v.raw"
    f.write_bytes(raw_header("evt3", 1280, 720) + np.array(words, "<u2").tobytes())
    with open_recording(f) as r:
        e = r.read_all().events
        assert r.stats["non_cd_events"] == 1
    t0 = (1 << 12) + 5
    assert e.t.tolist() == [t0] * 4
    assert e.x.tolist() == [100, 111, 113, 7]
    assert e.y.tolist() == [10, 10, 10, 11]
    assert e.p.tolist() == [1, 1, 1, -1]


def test_evt3_time_high_wrap_rule(tmp_path):
    # 4000 -> 100 steps back by >= 2048: a wrap (one loop of 2**24 us); 100 -> 90 does not.
    words = [0x8000 | 4000, 0x000A, 0x2001, 0x8000 | 100, 0x2002, 0x8000 | 3000, 0x2003, 0x8000 | 200, 0x6007, 0x2004]
    f, _ = _evt3_file(tmp_path, words)
    e = read(f)[0].events
    assert e.t.tolist() == [4000 << 12, (1 << 24) + (100 << 12), (1 << 24) + (3000 << 12), (2 << 24) + (200 << 12) + 7]
    g, h = _evt3_file(tmp_path, [0x8000 | 100, 0x000A, 0x2001, 0x8000 | 90, 0x2002], name="back.raw")
    with pytest.raises(FormatError, match="backwards") as ei:
        read(g)
    assert ei.value.offset == h + 4 * 2


def test_synthetic_files_decode_identically_in_faery(tmp_path):
    t, x, y, p = _events_with_gaps(5000, seed=3)
    for enc in ("evt2", "evt3"):
        f = tmp_path / f"{enc}.raw"
        write_raw(f, enc, Events(t, x, y, p, 1280, 720))
        fa = faery_decode(f)
        assert np.array_equal(fa["t"].astype(np.int64), t)
        assert np.array_equal(fa["x"], x) and np.array_equal(fa["y"], y)


def test_raw_without_size_scans_for_it(tmp_path):
    t, x, y, p = synthetic_events(500, 300, 200, seed=4)
    f = tmp_path / "n.raw"
    write_raw(f, "evt3", Events(t, x, y, p, 300, 200), header=b"% evt 3.0\n% plugin_name unknown_plugin\n")
    r = open_recording(f)
    assert (r.width, r.height) == (int(x.max()) + 1, int(y.max()) + 1)
    assert r.info.metadata["sensor_size_source"].startswith("scan")


# bad input -------------------------------------------------------------------------
def _evt3_file(tmp_path, words, header=None, name="bad.raw"):
    f = tmp_path / name
    hdr = raw_header("evt3", 1280, 720) if header is None else header
    f.write_bytes(hdr + np.array(words, "<u2").tobytes())
    return f, len(hdr)


def test_truncated_header(tmp_path):
    f = tmp_path / "h.raw"
    f.write_bytes(b"% evt 3.0\n% plugin_name hal_plu")
    with pytest.raises(FormatError, match="truncated RAW header") as ei:
        Evt3Reader(f)
    assert ei.value.offset == len(b"% evt 3.0\n")


def test_missing_evt_line(tmp_path):
    f = tmp_path / "m.raw"
    f.write_bytes(b"% plugin_name hal_plugin_gen41_evk3\n% serial_number 1\n" + b"\x00\x80" * 8)
    with pytest.raises(FormatError, match="no '% evt"):
        open_recording(f)


def test_evt3_file_opened_as_evt2(tmp_path):
    f, _ = _evt3_file(tmp_path, [0x8001, 0x000A, 0x2003])
    with pytest.raises(FormatError, match="header says EVT 3.0.*open it as evt3"):
        open_recording(f, format="evt2")
    with pytest.raises(FormatError, match="header says EVT 2.0"):
        Evt3Reader(_write_evt2(tmp_path))


def _write_evt2(tmp_path):
    f = tmp_path / "e2.raw"
    write_raw(f, "evt2", Events(np.array([1]), np.array([1]), np.array([1]), np.array([1]), 640, 480))
    return f


def test_odd_byte_count(tmp_path):
    f, h = _evt3_file(tmp_path, [0x8001, 0x000A, 0x2003])
    with open(f, "ab") as fh:
        fh.write(b"\x01")
    with pytest.raises(FormatError, match="truncated file") as ei:
        open_recording(f)
    assert ei.value.offset == h + 6
    rec, r = read(f, repair=True)
    assert len(rec.events) == 1 and r.repaired == {"truncated final word": 1}


def test_evt3_time_going_backwards_names_the_word(tmp_path):
    words = [0x8001, 0x6064, 0x000A, 0x2003, 0x6032, 0x2004, 0x2005]
    f, h = _evt3_file(tmp_path, words)
    with pytest.raises(FormatError, match="timestamp goes backwards") as ei:
        read(f)
    assert ei.value.offset == h + 5 * 2
    rec, r = read(f, repair=True)
    assert rec.events.x.tolist() == [3]
    assert r.repaired == {"timestamp goes backwards": 2}


def test_evt2_time_going_backwards_names_the_word(tmp_path):
    f = tmp_path / "b2.raw"
    hdr = raw_header("evt2", 640, 480)
    words = [(8 << 28) | 10, (1 << 28) | (5 << 22) | (3 << 11) | 4, (8 << 28) | 9, (1 << 28) | (1 << 11) | 2]
    f.write_bytes(hdr + np.array(words, "<u4").tobytes())
    with pytest.raises(FormatError, match="timestamp goes backwards") as ei:
        read(f)
    assert ei.value.offset == len(hdr) + 3 * 4


def test_pixel_outside_sensor_names_the_word(tmp_path):
    f, h = _evt3_file(tmp_path, [0x8001, 0x000A, 0x2003, 0x2000 | 1300])
    with pytest.raises(FormatError, match="pixel outside the sensor.*x=1300") as ei:
        read(f)
    assert ei.value.offset == h + 3 * 2
    rec, r = read(f, repair=True)
    assert len(rec.events) == 1 and r.repaired == {"pixel outside the sensor": 1}


def test_header_only_file_has_no_events(tmp_path):
    f, _ = _evt3_file(tmp_path, [])
    rec, _ = read(f)
    assert len(rec.events) == 0 and rec.triggers is None


# DAT ---------------------------------------------------------------------------------
def _dat(
    tmp_path, ts, x, y, p, header=b"% Data file containing N9Chronocam7Event2dE events.\n% Version 2\n", ev_type=0
):
    rec = np.empty((len(ts), 2), "<u4")
    rec[:, 0] = np.asarray(ts, np.int64) & 0xFFFFFFFF
    rec[:, 1] = np.asarray(x) | (np.asarray(y) << 14) | (np.asarray(p) << 28)
    f = tmp_path / "e.dat"
    f.write_bytes(header + bytes([ev_type, 8]) + rec.tobytes())
    return f, len(header) + 2


def test_dat_size_from_header_and_32_bit_wrap(tmp_path):
    ts = [10, 4_000_000_000, (1 << 32) + 5, (1 << 32) + 7]
    f, _ = _dat(
        tmp_path,
        ts,
        [1, 2, 3, 4],
        [5, 6, 7, 8],
        [0, 1, 1, 0],
        header=b"% Data file containing EventCD events.\n% Version 2\n% Width 640\n% Height 480\n",
        ev_type=0x0C,
    )
    rec, r = read(f)
    assert (r.width, r.height) == (640, 480)
    assert rec.events.t.tolist() == ts
    assert rec.events.p.tolist() == [-1, 1, 1, -1]
    assert r.info.metadata["event_type"] == "EventCD"


def test_dat_bad_polarity_names_the_record(tmp_path):
    f, h = _dat(tmp_path, [1, 2, 3], [1, 2, 3], [1, 2, 3], [0, 7, 1])
    with pytest.raises(FormatError, match="polarity") as ei:
        read(f)
    assert ei.value.offset == h + 8


def test_dat_truncated_record_and_unknown_type(tmp_path):
    f, h = _dat(tmp_path, [1, 2], [1, 2], [1, 2], [0, 1])
    with open(f, "ab") as fh:
        fh.write(b"\x00\x01\x02")
    with pytest.raises(FormatError, match="truncated file") as ei:
        DatReader(f)
    assert ei.value.offset == h + 16
    g, _ = _dat(tmp_path, [1], [1], [1], [0], ev_type=0x0E)
    with pytest.raises(FormatError, match="0x0E is not a CD event type"):
        DatReader(g)


@pytest.mark.parametrize(
    "header", [b"% Version 2\n% Width 640\n% Height 480\n", b"% Version 2\n% Width 640\n% Height 480\n%x\n"]
)
def test_dat_small_files_from_memory_equal_streamed_ones(tmp_path, header):
    # a file shorter than what the header read takes is decoded from that read (any alignment)
    n = 20_000
    rng = np.random.default_rng(1)
    ts, x, y, p = (
        np.sort(rng.integers(0, 10**6, n)),
        rng.integers(0, 640, n),
        rng.integers(0, 480, n),
        rng.integers(0, 2, n),
    )
    big, _ = _dat(tmp_path, ts, x, y, p, header=header)
    small = tmp_path / "small.dat"
    small.write_bytes(big.read_bytes()[: len(header) + 2 + 8 * 3000])
    with DatReader(big) as r:
        assert r.header.whole_file is None
        streamed = r.read_all().events
    for opened in (lambda: DatReader(small), lambda: open_recording(small)):
        with opened() as r:
            assert r.header.whole_file is not None
            ev = r.read_all().events
        assert ev == streamed[:3000]


def test_dat_time_backwards_names_the_record(tmp_path):
    f, h = _dat(tmp_path, [100, 50], [1, 2], [1, 2], [0, 1])
    with pytest.raises(FormatError, match="backwards") as ei:
        read(f)
    assert ei.value.offset == h + 8


# HDF5 --------------------------------------------------------------------------------
_CD = np.dtype(
    {"names": ["x", "y", "p", "t"], "formats": ["<u2", "<u2", "<i2", "<i8"], "offsets": [0, 2, 4, 8], "itemsize": 16}
)
_TRIG = np.dtype({"names": ["p", "t", "id"], "formats": ["<i2", "<i8", "<i2"], "offsets": [0, 8, 16], "itemsize": 24})


def _prophesee_h5(path: Path, n=3000, **ds_kw):
    h5py = pytest.importorskip("h5py")
    t, x, y, p = synthetic_events(n, 640, 480, seed=5)
    cd = np.zeros(len(t), _CD)
    cd["x"], cd["y"], cd["p"], cd["t"] = x, y, p > 0, t
    trig = np.zeros(3, _TRIG)
    trig["t"], trig["p"], trig["id"] = [t[0], t[len(t) // 2], t[-1]], [1, 0, 1], [0, 2, 1]
    with h5py.File(path, "w") as f:
        f.attrs["version"] = b"1.0"
        f.attrs["geometry"] = b"640x480"
        f.attrs["serial_number"] = b"00001234"
        f.create_dataset("CD/events", data=cd, chunks=(1024,), maxshape=(None,), **ds_kw)
        f.create_dataset("CD/indexes", data=np.zeros(2, [("id", "<u8"), ("ts", "<i8")]))
        f.create_dataset("EXT_TRIGGER/events", data=trig, chunks=(16,), maxshape=(None,), **ds_kw)
    return t, x, y, p, trig


@pytest.mark.parametrize("codec", [{}, {"compression": "gzip"}])
def test_prophesee_hdf5_reads(tmp_path, codec):
    f = tmp_path / "rec.hdf5"
    t, x, y, p, trig = _prophesee_h5(f, **codec)
    assert detect_format(f) == "prophesee_hdf5"
    rec, r = read(f)
    assert rec.events == type(rec.events)(t, x, y, p, 640, 480)
    assert rec.triggers.t.tolist() == trig["t"].tolist()
    assert rec.triggers.kind.tolist() == [1, 4, 3]
    assert r.info.metadata["serial"] == "00001234" and r.info.event_count == len(t)
    assert r.info.streams == ["events", "triggers"]


def test_prophesee_hdf5_with_ecf_codec_says_how_to_convert(tmp_path):
    hdf5plugin = pytest.importorskip("hdf5plugin")
    h5py = pytest.importorskip("h5py")
    if h5py.h5z.filter_avail(0x8ECF):
        pytest.skip("the ECF codec is installed here")
    f = tmp_path / "lz4.h5"
    _prophesee_h5(f, **hdf5plugin.LZ4())
    # Give the datasets' filter the ECF codec's id: a file as Metavision writes it, minus the codec.
    data = bytearray(f.read_bytes())
    name = b"HDF5 lz4 filter"
    pos = data.find(name)
    while pos >= 0:
        assert data[pos - 8 : pos - 6] == (32004).to_bytes(2, "little")
        data[pos - 8 : pos - 6] = (0x8ECF).to_bytes(2, "little")
        pos = data.find(name, pos + 1)
    g = tmp_path / "ecf.hdf5"
    g.write_bytes(bytes(data))
    assert detect_format(g) == "prophesee_hdf5"
    with pytest.raises(FormatError, match="ECF codec.*not installed.*metavision_file_to_dat"):
        open_recording(g)


def test_foreign_hdf5_is_not_claimed(tmp_path):
    h5py = pytest.importorskip("h5py")
    f = tmp_path / "other.h5"
    with h5py.File(f, "w") as h:
        h.create_dataset("events/x", data=np.arange(3))
    from evsort.inspection.io.prophesee_hdf5 import PropheseeHdf5Reader

    assert not PropheseeHdf5Reader.sniff(f.read_bytes()[:64], f)
    with pytest.raises(FormatError, match="no 'CD/events'"):
        PropheseeHdf5Reader(f)


# bench ---------------------------------------------------------------------------------
def test_bench_rows_cover_all_implementations(real):
    path = real("evt3/gen41_1280x720_pedestrians_cut_5000ev.raw")
    rows = bench_prophesee([path], synthetic_events_n=20000, repeat=1)
    impls = {(r.task, r.implementation, r.extra["file"]) for r in rows}
    for impl in ("evsort", "faery", "expelliarmus"):
        assert ("read evt3", impl, path.name) in impls
        assert ("read evt2", impl, "synthetic 0.02M events") in impls
    assert {r.events for r in rows if r.extra["file"] == path.name} == {5000}
    assert all(r.seconds > 0 for r in rows)


def test_long_header_is_read_whole(tmp_path):
    lines = b"".join(b"%% comment line %05d with some padding text to make it long\n" % i for i in range(400))
    f = tmp_path / "long.raw"
    hdr = b"% evt 3.0\n% geometry 640x480\n" + lines
    f.write_bytes(hdr + np.array([0x8001, 0x000A, 0x2003], "<u2").tobytes())
    with open_recording(f) as r:
        assert r.data_offset == len(hdr) and len(hdr) > 16384
        assert r.read_all().events.x.tolist() == [3]


def test_encoder_refuses_a_too_small_buffer():
    from evsort.inspection.io.evt3 import encode_evt3, evt3_words_bound

    t = np.array([0, 10_000_000], np.int64)
    xy = np.array([1, 2], np.uint16)
    p = np.array([1, -1], np.int8)
    none = np.empty(0, np.int64)
    with pytest.raises(ValueError, match="output too small"):
        encode_evt3(t, xy, xy, p, none, none, np.array([-1, 0, -1], np.int64), np.empty(64, np.int64))
    out = np.empty(evt3_words_bound(2, 0, 10_000_000), np.int64)
    assert encode_evt3(t, xy, xy, p, none, none, np.array([-1, 0, -1], np.int64), out) > 2441


def test_runaway_vector_base_is_reported_not_wrapped(tmp_path):
    # 5462 VECT_12 words after one VECT_BASE_X: base x = 65544, which a uint16 would wrap to 8.
    words = [0x8001, 0x000A, 0x3000] + [0x4000] * 5462 + [0x4001]
    f, _ = _evt3_file(tmp_path, words)
    with pytest.raises(FormatError, match="pixel outside the sensor"):
        read(f)


def test_unsupported_raw_encoding_is_named(tmp_path):
    f = tmp_path / "e21.raw"
    f.write_bytes(b"% format EVT21;height=720;width=1280\n% end\n" + b"\x00" * 16)
    assert detect_format(f) == "evt2"
    with pytest.raises(FormatError, match="EVT 2.1: evsort decodes RAW EVT 2.0 and EVT 3.0 only"):
        open_recording(f)


def test_dat_with_date_only_header(tmp_path):
    f, _ = _dat(tmp_path, [1, 2], [3, 4], [5, 6], [0, 1], header=b"% Date 2017-10-31 11:27:54\n")
    assert detect_format(f) == "dat"
    assert read(f)[0].events.x.tolist() == [3, 4]


def test_prophesee_hdf5_streams_triggers_beside_event_chunks(tmp_path):
    from evsort.inspection.io import prophesee_hdf5

    f = tmp_path / "rec.h5"
    t, *_ , trig = _prophesee_h5(f, n=3000)
    with prophesee_hdf5.PropheseeHdf5Reader(f, chunk_events=700) as r:
        chunks = list(r.chunks())
    assert [len(c.events) for c in chunks] == [700, 700, 700, 700, len(t) - 2800]
    got = []
    for c in chunks:
        if c.triggers is not None:
            assert c.triggers.t.max() <= c.events.t[-1] or c is chunks[-1]
            got += c.triggers.t.tolist()
    assert got == trig["t"].tolist()
