"""jAER AEDAT 2.0 reader: real DVS128/DAVIS240C samples and hand-made files with known answers."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.io import detect_format, open_recording
from evsort.inspection.io.aedat2 import Aedat2Reader

DVS128_HEADER = (
    b"#!AER-DAT2.0\r\n# This is a raw AE data file\r\n"
    b"# AEChip: ch.unizh.ini.jaer.chip.retina.DVS128\r\n#End Of ASCII Header\r\n"
)
DAVIS_HEADER = (
    b"#!AER-DAT2.0\r\n# HardwareInterface: DAVIS FX2 84010032\r\n# AEChip: eu.seebetter.ini.chips.davis.DAVIS240C\r\n"
    b'#                <entry key="ImuAccelScale" value="ImuAccelScaleG8"/>\r\n'
    b'#                <entry key="ImuGyroScale" value="GyroFullScaleDegPerSec1000"/>\r\n'
)


def _records(pairs) -> bytes:
    return b"".join(struct.pack(">II", a & 0xFFFFFFFF, t & 0xFFFFFFFF) for a, t in pairs)


def dvs128_addr(x_raw: int, y_raw: int, off: bool) -> int:
    return (y_raw << 8) | (x_raw << 1) | int(off)


def davis_dvs(x_raw: int, y_raw: int, on: bool) -> int:
    return (y_raw << 22) | (x_raw << 12) | (int(on) << 11)


def davis_imu(code: int, value: int) -> int:
    return 0x80000C00 | (code << 28) | ((value & 0xFFFF) << 12)


# real files ------------------------------------------------------------------------------

REAL = [
    ("aedat2/dvs128_jaer_2017-03-21_short.aedat", 128, 128, 130114, 0),
    ("aedat2/dvs128_jaer_2017-03-21T16-00-20.aedat", 128, 128, 370039, 0),
    ("aedat2/davis240c_IMU_rotDisk.aedat", 240, 180, 374296, 51688),
    ("aedat2/davis240c_IMU_translBoxes.aedat", 240, 180, 162771, 33837),
]


@pytest.mark.real_data
@pytest.mark.parametrize("rel, w, h, n, non_dvs", REAL, ids=[r[0] for r in REAL])
def test_real_files_match_sources(real, rel, w, h, n, non_dvs):
    path = real(rel)
    assert detect_format(path) == "aedat2"
    with open_recording(path) as r:
        rec = r.read_all()
        assert (r.width, r.height) == (w, h)
        assert len(rec.events) == n
        n_imu = 0 if rec.imu is None else len(rec.imu)
        # every non-DVS word of these files is an IMU word: 7 per sample, the rest cut-off pieces
        assert 7 * n_imu + r.info.metadata.get("imu_words_bad", 0) + r.info.metadata["aps_words_skipped"] == non_dvs
    assert np.all(np.diff(rec.events.t) >= 0)
    assert rec.events.x.max() == w - 1 and rec.events.y.max() == h - 1


@pytest.mark.real_data
def test_real_davis_imu_is_scaled_to_g(real):
    """The header says ±8 g: at rest the accelerometer reads about 1 g, mostly along -y (camera up)."""
    with open_recording(real("aedat2/davis240c_IMU_translBoxes.aedat")) as r:
        imu = r.read_all().imu
    norm = np.linalg.norm(imu.accel, axis=1)
    assert 0.95 < float(np.median(norm)) < 1.05
    assert float(np.median(imu.accel[:, 1])) < -0.9
    assert 20 < float(np.median(imu.temperature)) < 40
    assert np.all(np.diff(imu.t) >= 0)


@pytest.mark.real_data
def test_real_chunking_does_not_change_the_result(real):
    path = real("aedat2/davis240c_IMU_rotDisk.aedat")
    a = Aedat2Reader(path).read_all()
    b = Aedat2Reader(path, chunk_records=1001).read_all()  # IMU samples cut by chunk ends
    assert a.events == b.events
    assert np.array_equal(a.imu.t, b.imu.t) and np.array_equal(a.imu.gyro, b.imu.gyro)


# hand-made files ---------------------------------------------------------------------------


def test_dvs128_layout_mirrors_x_and_counts_rows_from_the_top(tmp_path):
    f = tmp_path / "a.aedat"
    f.write_bytes(DVS128_HEADER + _records([
        (dvs128_addr(0, 0, off=False), 10),     # raw (0, 0) ON  -> x 127, y 127
        (dvs128_addr(5, 120, off=True), 20),    # raw (5, 120) OFF -> x 122, y 7
        (0x8000, 25),                           # sync event -> trigger
        (dvs128_addr(127, 127, off=False), 30),
    ]))
    with open_recording(f) as r:
        rec = r.read_all()
        assert (r.width, r.height) == (128, 128)
    ev = rec.events
    assert ev.t.tolist() == [10, 20, 30]
    assert ev.x.tolist() == [127, 122, 0]
    assert ev.y.tolist() == [127, 7, 0]
    assert ev.p.tolist() == [1, -1, 1]
    assert rec.triggers.t.tolist() == [25]


def test_timestamp_wrap_is_unwrapped(tmp_path):
    f = tmp_path / "wrap.aedat"
    f.write_bytes(DVS128_HEADER + _records([
        (dvs128_addr(1, 1, False), 0xFFFFFFF0),
        (dvs128_addr(1, 1, False), 0xFFFFFFFF),
        (dvs128_addr(1, 1, False), 0x00000010),  # wrapped: 2**32 + 16
        (dvs128_addr(1, 1, False), 0x00000020),
    ]))
    ev = open_recording(f).read_all().events
    assert ev.t.tolist() == [0xFFFFFFF0, 0xFFFFFFFF, (1 << 32) + 0x10, (1 << 32) + 0x20]


def test_davis_words_events_imu_aps_and_triggers(tmp_path):
    imu_vals = [-4096, 100, 4096, 340, 328, -328, 0]  # ax ay az temp gx gy gz (raw LSB)
    words = [
        (davis_dvs(0, 0, on=True), 100),                 # -> x 239, y 179, ON
        (0x80000000 | (3 << 12) | 512, 101),           # APS sample word: skipped
        *[(davis_imu(k, v), 105) for k, v in enumerate(imu_vals)],
        (0x400 | 3, 106),                              # external input, rising edge
        (davis_dvs(239, 179, on=False), 110),            # -> x 0, y 0, OFF
    ]
    f = tmp_path / "davis.aedat"
    f.write_bytes(DAVIS_HEADER + _records(words))
    with open_recording(f) as r:
        rec = r.read_all()
        assert (r.width, r.height) == (240, 180)
        assert r.info.metadata["aps_words_skipped"] == 1
    ev = rec.events
    assert ev.t.tolist() == [100, 110]
    assert ev.x.tolist() == [239, 0] and ev.y.tolist() == [179, 0]
    assert ev.p.tolist() == [1, -1]
    assert rec.triggers.t.tolist() == [106] and rec.triggers.kind.tolist() == [3]
    imu = rec.imu
    assert imu.t.tolist() == [105]
    # ±8 g -> 4096 LSB/g; jAER's signs: ax and gx, gz negated
    np.testing.assert_allclose(imu.accel[0], [1.0, 100 / 4096, 1.0], rtol=1e-6)
    np.testing.assert_allclose(imu.gyro[0], [-10.0, -10.0, 0.0], rtol=1e-3)
    np.testing.assert_allclose(imu.temperature[0], 36.0, rtol=1e-6)


def test_davis_imu_sample_cut_by_the_chunk_end(tmp_path):
    words = [(davis_dvs(1, 1, True), 1)] * 5 + [(davis_imu(k, k), 2) for k in range(7)] + [(davis_dvs(2, 2, True), 3)]
    f = tmp_path / "cut.aedat"
    f.write_bytes(DAVIS_HEADER + _records(words))
    for chunk in (7, 8, 9, 10, 11, 100):
        rec = Aedat2Reader(f, chunk_records=chunk).read_all()
        assert len(rec.events) == 6, chunk
        assert len(rec.imu) == 1 and rec.imu.t.tolist() == [2], chunk


def test_unknown_chip_takes_layout_and_size_from_the_data(tmp_path):
    f = tmp_path / "unknown.aedat"
    f.write_bytes(b"#!AER-DAT2.0\r\n# AEChip: some.unknown.Chip\r\n" + _records([
        (davis_dvs(10, 20, True), 1), (davis_dvs(99, 49, False), 2)]))
    with open_recording(f) as r:
        assert (r.width, r.height) == (100, 50)
        ev = r.read_all().events
    assert ev.x.tolist() == [89, 0] and ev.y.tolist() == [29, 0]


# bad input ------------------------------------------------------------------------------


def test_truncated_record_is_reported_at_its_offset(tmp_path):
    data = DVS128_HEADER + _records([(dvs128_addr(1, 1, False), 1), (dvs128_addr(1, 1, False), 2)])
    f = tmp_path / "trunc.aedat"
    f.write_bytes(data + b"\x00\x01\x02")
    with pytest.raises(FormatError) as e:
        open_recording(f).read_all()
    assert e.value.offset == len(data) and "truncated" in e.value.reason
    r = open_recording(f, repair=True)
    assert len(r.read_all().events) == 2 and r.repaired == {"truncated record": 1}


def test_time_going_back_points_at_the_record(tmp_path):
    f = tmp_path / "back.aedat"
    f.write_bytes(DVS128_HEADER + _records([(dvs128_addr(1, 1, False), t) for t in (10, 20, 15, 30)]))
    with pytest.raises(FormatError) as e:
        open_recording(f).read_all()
    assert e.value.offset == len(DVS128_HEADER) + 2 * 8
    r = open_recording(f, repair=True)
    assert r.read_all().events.t.tolist() == [10, 20, 30]
    assert r.repaired == {"timestamp goes backwards": 1}


def test_pixel_outside_the_sensor_is_an_error(tmp_path):
    f = tmp_path / "out.aedat"
    f.write_bytes(DAVIS_HEADER + _records([(davis_dvs(300, 10, True), 1)]))
    with pytest.raises(FormatError, match="outside the sensor"):
        open_recording(f).read_all()


def test_wrong_magic_and_unended_header(tmp_path):
    f = tmp_path / "bad.aedat"
    f.write_bytes(b"#!AER-DAT9.9\r\n" + bytes(16))
    with pytest.raises(FormatError):
        open_recording(f)
    with pytest.raises(FormatError):
        Aedat2Reader(f)
    g = tmp_path / "noend.aedat"
    g.write_bytes(b"#!AER-DAT2.0\r\n# header without end")
    with pytest.raises(FormatError, match="header"):
        Aedat2Reader(g)


def test_davis346_agrees_with_tonic(tmp_path):
    """tonic's DAVIS346 AEDAT 2.0 decoder (bit layout from jAER) gives the same pixels, polarity and times."""
    tonic_io = pytest.importorskip("tonic.io")
    rng = np.random.default_rng(5)
    n = 500
    xr, yr, on = rng.integers(0, 346, n), rng.integers(0, 260, n), rng.integers(0, 2, n)
    t = np.cumsum(rng.integers(0, 50, n))
    f = tmp_path / "d346.aedat"
    f.write_bytes(b"#!AER-DAT2.0\r\n# AEChip: eu.seebetter.ini.chips.davis.Davis346B\r\n"
                  + _records([(davis_dvs(int(a), int(b), bool(c)), int(d)) for a, b, c, d in zip(xr, yr, on, t)]))
    with open_recording(f) as r:
        assert (r.width, r.height) == (346, 260)
        ev = r.read_all().events
    _, _, ref = tonic_io.read_davis_346(str(f))
    assert np.array_equal(ev.x, ref["x"]) and np.array_equal(ev.y, ref["y"])
    assert np.array_equal(ev.t, ref["t"]) and np.array_equal(ev.p > 0, ref["p"] > 0)


def test_bad_davis_event_after_imu_words_points_at_its_record(tmp_path):
    words = (
        [(davis_dvs(1, 1, True), 1)]
        + [(davis_imu(k, 0), 2) for k in range(7)]
        + [(0x400 | 2, 3), (davis_dvs(250, 1, True), 4)]
    )
    f = tmp_path / "bad.aedat"
    f.write_bytes(DAVIS_HEADER + _records(words))
    with pytest.raises(FormatError, match="outside the sensor") as e:
        open_recording(f).read_all()
    assert e.value.offset == len(DAVIS_HEADER) + 9 * 8
