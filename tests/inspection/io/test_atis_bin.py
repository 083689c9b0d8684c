"""N-MNIST / N-Caltech101 40-bit binary reader."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.io import detect_format, open_recording
from evsort.inspection.io.atis_bin import AtisBinReader


def record(x: int, y: int, on: bool, t: int) -> bytes:
    return bytes([x, y, (int(on) << 7) | ((t >> 16) & 0x7F), (t >> 8) & 0xFF, t & 0xFF])


@pytest.mark.real_data
@pytest.mark.parametrize(
    "rel, n, size",
    [
        ("atis_bin/nmnist_tonic_sample.bin", 4325, (34, 34)),
        ("atis_bin/ncaltech101_faces_easy_0001.bin", 67445, (151, 173)),
    ],
)
def test_real_files(real, rel, n, size):
    path = real(rel)
    assert detect_format(path) == "atis-bin"
    with open_recording(path) as r:
        ev = r.read_all().events
        assert (r.width, r.height) == size
    assert len(ev) == n
    raw = np.fromfile(path, np.uint8).reshape(-1, 5).astype(np.int64)
    assert np.array_equal(ev.x, raw[:, 0]) and np.array_equal(ev.y, raw[:, 1])
    assert np.array_equal(ev.t, ((raw[:, 2] & 0x7F) << 16) | (raw[:, 3] << 8) | raw[:, 4])


def test_known_bytes_and_the_overflow_marker(tmp_path):
    f = tmp_path / "s.bin"
    data = (
        record(1, 2, True, 100)
        + record(33, 0, False, (1 << 23) - 1)
        + record(0, 240, False, 0)
        + record(5, 6, True, (1 << 23) - 100)
    )
    f.write_bytes(data)
    r = AtisBinReader(f)
    ev = r.read_all().events
    assert (r.width, r.height) == (34, 34)
    assert ev.x.tolist() == [1, 33, 5] and ev.y.tolist() == [2, 0, 6]
    assert ev.p.tolist() == [1, -1, 1]
    # the y=240 record is a marker: later timestamps move on by 2**13 us (the dataset's own convention)
    assert ev.t.tolist() == [100, (1 << 23) - 1, (1 << 23) - 100 + 8192]
    assert r.info.metadata["overflow_markers"] == 1


def test_overflow_marker_shifts_all_later_events(tmp_path):
    f = tmp_path / "o.bin"
    f.write_bytes(
        record(1, 1, True, 10)
        + record(0, 240, False, 0)
        + record(1, 1, True, 20)
        + record(0, 240, False, 0)
        + record(1, 1, True, 30)
    )
    ev = AtisBinReader(f, chunk_events=2).read_all().events
    assert ev.t.tolist() == [10, 20 + 8192, 30 + 2 * 8192]


def test_size_rule_and_options(tmp_path):
    f = tmp_path / "c.bin"
    f.write_bytes(record(40, 2, True, 1) + record(3, 90, True, 2))
    r = AtisBinReader(f)
    assert (r.width, r.height) == (41, 91)  # larger than N-MNIST's 34x34: largest x/y + 1
    r = AtisBinReader(f, width=304, height=240)
    assert (r.width, r.height) == (304, 240)


def test_truncated_file(tmp_path):
    f = tmp_path / "t.bin"
    f.write_bytes(record(1, 1, True, 1) + record(1, 1, True, 2)[:3])
    with pytest.raises(FormatError) as e:
        open_recording(f).read_all()
    assert e.value.offset == 5 and "truncated" in e.value.reason
    r = open_recording(f, repair=True)
    assert len(r.read_all().events) == 1 and r.repaired == {"truncated record": 1}


def test_time_going_back_points_at_the_record(tmp_path):
    f = tmp_path / "b.bin"
    f.write_bytes(record(1, 1, True, 50) + record(1, 1, True, 60) + record(1, 1, True, 40))
    with pytest.raises(FormatError) as e:
        open_recording(f).read_all()
    assert e.value.offset == 10


def test_empty_file(tmp_path):
    f = tmp_path / "e.bin"
    f.write_bytes(b"")
    with pytest.raises(FormatError, match="empty"):
        AtisBinReader(f)


def test_error_after_an_overflow_marker_points_at_the_record(tmp_path):
    f = tmp_path / "m.bin"
    f.write_bytes(record(1, 1, True, 10) + record(0, 240, False, 0) + record(1, 1, True, 20) + record(50, 1, True, 30))
    with pytest.raises(FormatError, match="outside") as e:
        AtisBinReader(f, width=34, height=34).read_all()
    assert e.value.offset == 15
