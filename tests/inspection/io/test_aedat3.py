"""AEDAT 3.1 reader on files built byte by byte from the specification (no real sample exists)."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.io import detect_format, open_recording
from evsort.inspection.io.aedat3 import Aedat3Reader

HEADER = (
    b"#!AER-DAT3.1\r\n#Format: RAW\r\n#Source 1: DAVIS240C\r\n"
    b"#Start-Time: 2017-05-18 13:23:50 (TZ-0700)\r\n#!END-HEADER\r\n"
)


def packet(
    etype: int, size: int, ts_offset: int, overflow: int, body: bytes, number: int, valid: int | None = None
) -> bytes:
    valid = number if valid is None else valid
    return struct.pack("<hhiiiiii", etype, 1, size, ts_offset, overflow, number, number, valid) + body


def polarity(events, overflow=0) -> bytes:
    """events: (t, x, y, on, valid)."""
    body = b"".join(struct.pack("<Ii", (x << 17) | (y << 2) | (int(on) << 1) | int(v), t) for t, x, y, on, v in events)
    return packet(1, 8, 4, overflow, body, len(events), sum(e[4] for e in events))


def special(events, overflow=0) -> bytes:
    body = b"".join(struct.pack("<Ii", (kind << 1) | 1, t) for t, kind in events)
    return packet(0, 8, 4, overflow, body, len(events))


def imu6(samples, overflow=0) -> bytes:
    body = b"".join(struct.pack("<Ii7f", 1, t, *vals) for t, vals in samples)
    return packet(3, 36, 4, overflow, body, len(samples))


def frame(t_exp_start, t_exp_end, img: np.ndarray, pos=(0, 0), overflow=0, pad_to: int | None = None) -> bytes:
    ly, lx = img.shape
    body = struct.pack("<Iiiiiiiii", 1 | (1 << 1), t_exp_start - 5, t_exp_end + 5, t_exp_start, t_exp_end, lx, ly, *pos)
    body += img.astype("<u2").tobytes()
    size = pad_to or len(body)
    body += bytes(size - len(body))
    return packet(2, size, 12, overflow, body, 1)


def test_polarity_special_imu_and_frames(tmp_path):
    img = np.arange(4 * 6, dtype=np.uint16).reshape(4, 6) * 100
    data = HEADER
    data += polarity([(10, 0, 0, True, 1), (11, 239, 179, False, 1), (12, 5, 5, True, 0)])
    data += special([(13, 2), (14, 3), (15, 1)])  # rising, falling edge; a timestamp reset (not a trigger)
    data += imu6([(16, (0.0, -1.0, 0.5, 1.0, 2.0, 3.0, 25.0))])
    data += frame(20, 120, img, pos=(10, 20), pad_to=36 + 2 * 240 * 180)
    data += polarity([(5, 7, 8, True, 1)], overflow=1)  # (1 << 31) + 5
    f = tmp_path / "rec.aedat"
    f.write_bytes(data)
    assert detect_format(f) == "aedat3"
    with open_recording(f) as r:
        assert (r.width, r.height) == (240, 180)
        assert set(r.info.streams) == {"events", "frames", "imu", "triggers"}
        rec = r.read_all()
        assert r.info.metadata["invalid_events"] == 1
        assert r.info.metadata["special_other"] == 1
    ev = rec.events
    assert ev.t.tolist() == [10, 11, (1 << 31) + 5]
    assert ev.x.tolist() == [0, 239, 7] and ev.y.tolist() == [0, 179, 8]
    assert ev.p.tolist() == [1, -1, 1]
    assert rec.triggers.t.tolist() == [13, 14] and rec.triggers.kind.tolist() == [2, 3]
    assert rec.imu.t.tolist() == [16]
    np.testing.assert_allclose(rec.imu.accel[0], [0.0, -1.0, 0.5])
    np.testing.assert_allclose(rec.imu.gyro[0], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(rec.imu.temperature[0], 25.0)
    fr = rec.frames
    assert fr.t.tolist() == [20] and fr.exposure_us.tolist() == [100]
    assert fr.images.shape == (1, 180, 240)
    assert np.array_equal(fr.images[0, 20:24, 10:16], img)
    assert fr.images[0].sum() == img.sum()


def test_large_packet_is_split_into_bounded_chunks(tmp_path):
    n = 2500
    events = [(i, i % 240, (i // 240) % 180, i % 2 == 0, 1) for i in range(n)]
    f = tmp_path / "big.aedat"
    f.write_bytes(HEADER + polarity(events))
    r = Aedat3Reader(f, chunk_events=1000)
    sizes = [len(c.events) for c in r.chunks()]
    assert max(sizes) <= 1000 and sum(sizes) == n
    ev = Aedat3Reader(f).read_all().events
    assert ev.t.tolist() == list(range(n))
    assert ev.x.tolist() == [e[1] for e in events]


def test_unknown_source_gets_the_size_from_the_data(tmp_path):
    f = tmp_path / "u.aedat"
    f.write_bytes(HEADER.replace(b"DAVIS240C", b"MysteryCam") + polarity([(1, 30, 40, True, 1), (2, 9, 3, False, 1)]))
    r = open_recording(f)
    assert (r.width, r.height) == (31, 41)
    assert r.info.metadata["sensor_size_from"].startswith("largest")


def test_dvs128_source(tmp_path):
    f = tmp_path / "g.aedat"
    f.write_bytes(HEADER.replace(b"DAVIS240C", b"DVS128") + polarity([(1, 127, 127, True, 1)]))
    r = open_recording(f)
    assert (r.width, r.height) == (128, 128)


def test_truncated_packet_reports_its_offset(tmp_path):
    good = HEADER + polarity([(1, 1, 1, True, 1)])
    f = tmp_path / "t.aedat"
    f.write_bytes(good + polarity([(2, 1, 1, True, 1), (3, 1, 1, True, 1)])[:-5])
    with pytest.raises(FormatError) as e:
        open_recording(f)
    assert e.value.offset == len(good) and "truncated" in e.value.reason
    g = tmp_path / "h.aedat"
    g.write_bytes(good + b"\x01\x00\x01")
    with pytest.raises(FormatError) as e:
        open_recording(g)
    assert e.value.offset == len(good) and "header" in e.value.reason


def test_corrupt_packet_header(tmp_path):
    f = tmp_path / "c.aedat"
    f.write_bytes(HEADER + struct.pack("<hhiiiiii", 1, 1, 0, 4, 0, 1, 1, 1) + bytes(8))
    with pytest.raises(FormatError, match="corrupt packet header") as e:
        open_recording(f)
    assert e.value.offset == len(HEADER)


def test_missing_end_of_header(tmp_path):
    f = tmp_path / "m.aedat"
    f.write_bytes(b"#!AER-DAT3.1\r\n#Format: RAW\r\n" + bytes(40))
    with pytest.raises(FormatError, match="END-HEADER"):
        open_recording(f)


def test_time_going_back_is_reported(tmp_path):
    f = tmp_path / "b.aedat"
    f.write_bytes(HEADER + polarity([(10, 1, 1, True, 1), (5, 1, 1, True, 1)]))
    with pytest.raises(FormatError, match="backwards") as e:
        open_recording(f).read_all()
    assert e.value.offset == len(HEADER) + 28 + 8  # the second event's record
    r = open_recording(f, repair=True)
    assert r.read_all().events.t.tolist() == [10]


def test_polarity_layout_agrees_with_tonic(tmp_path):
    """tonic's AEDAT 3.1 packet walker (used for DVS Gesture) finds the same records.

    (tonic 1.x's ``read_dvs_ibm`` itself fails to unpack its header helper, so its
    two building blocks are used, with the address fields of the specification.)
    """
    tonic_io = pytest.importorskip("tonic.io")
    rng = np.random.default_rng(2)
    events = [
        (int(t), int(x), int(y), bool(p), 1)
        for t, x, y, p in zip(
            np.cumsum(rng.integers(0, 9, 300)),
            rng.integers(0, 128, 300),
            rng.integers(0, 128, 300),
            rng.integers(0, 2, 300),
        )
    ]
    f = tmp_path / "gesture.aedat"
    f.write_bytes(HEADER.replace(b"DAVIS240C", b"DVS128") + polarity(events[:100]) + polarity(events[100:]))
    ev = open_recording(f).read_all().events
    version, start, *_ = tonic_io.read_aedat_header_from_file(str(f))
    raw = tonic_io.get_aer_events_from_file(str(f), version, start)
    addr = raw["address"].astype(np.int64)
    assert np.array_equal(ev.t, raw["timeStamp"])
    assert np.array_equal(ev.x, (addr >> 17) & 0x7FFF) and np.array_equal(ev.y, (addr >> 2) & 0x7FFF)
    assert np.array_equal(ev.p > 0, (addr >> 1) & 1 == 1)
