"""ROS 2 bag reader: the three real .db3 samples and hand-made bags with known answers."""

from __future__ import annotations

import sqlite3
import struct

import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.io import detect_format, open_recording
from evsort.inspection.io.rosbag2 import Rosbag2Reader, parse_event_packet

REAL = [
    # (file, size, packets, first/last sensor time span in s)
    ("rosbag/ros2_evt3_640x480_event_camera_py_test_events_1.db3", (640, 480), 517, 2.08),
    ("rosbag/ros2_libcaer_640x480_rollover_0.db3", (640, 480), 201, 2.0),
    ("rosbag/ros2_evt3_1280x720_trigger_0.db3", (1280, 720), 105, 1.25),
]


@pytest.mark.real_data
@pytest.mark.parametrize("rel, size, packets, span_s", REAL, ids=[r[0] for r in REAL])
def test_real_bags(real, rel, size, packets, span_s):
    path = real(rel)
    assert detect_format(path) == "rosbag2"
    with open_recording(path) as r:
        assert (r.width, r.height) == size
        assert r.info.metadata["messages"] == packets
        ev = r.read_all().events
    assert len(ev) > 10_000
    assert np.all(np.diff(ev.t) >= 0)
    assert abs((ev.t[-1] - ev.t[0]) / 1e6 - span_s) < 0.02
    assert ev.x.max() < size[0] and ev.y.max() < size[1]
    assert 0.2 < float(np.mean(ev.p > 0)) < 0.8


@pytest.mark.real_data
def test_real_evt3_payload_size_matches_sources(real):
    con = sqlite3.connect(real("rosbag/ros2_evt3_640x480_event_camera_py_test_events_1.db3"))
    total = sum(len(parse_event_packet(b)["events"]) for (b,) in con.execute("SELECT data FROM messages"))
    con.close()
    assert abs(total / 1e6 - 2.25) < 0.01  # SOURCES.md: 2.25 MB of EVT3 payload


@pytest.mark.real_data
def test_real_evt3_bag_decodes_like_the_raw_reader_of_its_payload(real, tmp_path):
    """The bag's packets, concatenated after a RAW header, read by the EVT 3.0 file reader give the same events."""
    path = real("rosbag/ros2_evt3_1280x720_trigger_0.db3")
    con = sqlite3.connect(path)
    payload = b"".join(
        bytes(parse_event_packet(b)["events"])
        for (b,) in con.execute("SELECT data FROM messages ORDER BY timestamp, id")
    )
    con.close()
    raw = tmp_path / "x.raw"
    raw.write_bytes(b"% evt 3.0\n% format EVT3;height=720;width=1280\n% geometry 1280x720\n% end\n" + payload)
    try:
        ref = open_recording(raw).read_all().events
    except FormatError as e:  # pragma: no cover - depends on the EVT3 reader's header rules
        pytest.skip(f"EVT3 reader refuses the synthetic header: {e}")
    assert open_recording(path).read_all().events == ref


# hand-made bags ---------------------------------------------------------------------------


def _libcaer(events) -> bytes:
    return b"".join(struct.pack("<Ii", (x << 17) | (y << 2) | (int(on) << 1) | 1, t) for t, x, y, on in events)


def test_libcaer_bag_with_rollover_inside_a_packet(tmp_path, rosbag):
    base = 1_700_000_000_000_000_123  # ns
    p1 = _libcaer([(10, 1, 2, True), ((1 << 31) - 1, 639, 479, False), (5, 3, 4, True)])  # rolls over
    p2 = _libcaer([(20, 5, 6, False)])
    f = tmp_path / "b.db3"
    rosbag.write(
        f,
        [rosbag.packet("libcaer", p1, time_base=base), rosbag.packet("libcaer", p2, time_base=base + (1 << 31) * 1000)],
    )
    assert detect_format(f) == "rosbag2"
    with open_recording(f) as r:
        assert (r.width, r.height) == (640, 480) and r.info.metadata["encoding"] == "libcaer"
        ev = r.read_all().events
    b_us = base // 1000
    assert ev.t.tolist() == [b_us + 10, b_us + (1 << 31) - 1, b_us + (1 << 31) + 5, b_us + (1 << 31) + 20]
    assert ev.x.tolist() == [1, 639, 3, 5] and ev.y.tolist() == [2, 479, 4, 6]
    assert ev.p.tolist() == [1, -1, 1, -1]


def _evt3(words) -> bytes:
    return np.array(words, "<u2").tobytes()


def test_evt3_state_carries_across_packets(tmp_path, rosbag):
    th, tl = 0x8000, 0x6000
    pkt1 = _evt3([th | 1, tl | 5, 0x0000 | 7, 0x2000 | 0x800 | 3])  # t = 4096 + 5, y 7, x 3 ON
    pkt2 = _evt3(
        [0x2000 | 4, tl | 9, 0x3000 | 10, 0x5000 | 0b101, 0xA000 | (2 << 8) | 1]
    )  # same row; vector at x 10, 12 OFF; trigger
    f = tmp_path / "e.db3"
    rosbag.write(f, [rosbag.packet("evt3", pkt1, 64, 32), rosbag.packet("evt3", pkt2, 64, 32)])
    with open_recording(f) as r:
        rec = r.read_all()
    ev = rec.events
    assert ev.t.tolist() == [4101, 4101, 4105, 4105]
    assert ev.x.tolist() == [3, 4, 10, 12] and ev.y.tolist() == [7, 7, 7, 7]
    assert ev.p.tolist() == [1, -1, -1, -1]
    assert rec.triggers.t.tolist() == [4105] and rec.triggers.kind.tolist() == [5]


def test_not_an_event_bag_and_bad_messages(tmp_path, rosbag):
    other = tmp_path / "o.db3"
    rosbag.write(other, [b"\x00\x01\x00\x00"], msg_type="sensor_msgs/msg/Image")
    assert not Rosbag2Reader.sniff(other.read_bytes()[:100], other)
    with pytest.raises(FormatError, match="no topic of type"):
        Rosbag2Reader(other)
    trunc = tmp_path / "t.db3"
    rosbag.write(trunc, [rosbag.packet("libcaer", _libcaer([(1, 1, 1, True)]))[:-3]])
    with pytest.raises(FormatError, match="message 1:"):
        Rosbag2Reader(trunc)
    enc = tmp_path / "m.db3"
    rosbag.write(enc, [rosbag.packet("mono", b"")])
    with pytest.raises(FormatError, match="encoding 'mono'"):
        Rosbag2Reader(enc)
    odd = tmp_path / "d.db3"
    rosbag.write(odd, [rosbag.packet("libcaer", b"\x00" * 12)])
    with pytest.raises(FormatError, match="8-byte"):
        Rosbag2Reader(odd).read_all()


def test_time_going_back_names_the_message(tmp_path, rosbag):
    f = tmp_path / "back.db3"
    rosbag.write(f, [rosbag.packet("libcaer", _libcaer([(100, 1, 1, True)]), time_base=10**9),
             rosbag.packet("libcaer", _libcaer([(5, 1, 1, True)]), time_base=0)])
    with pytest.raises(FormatError, match="backwards"):
        open_recording(f).read_all()
    r = open_recording(f, repair=True)
    assert len(r.read_all().events) == 1


@pytest.mark.real_data
def test_real_evt3_bag_matches_event_camera_py_figures(real):
    """event_camera_py's own test of this bag (tests/test_1.py) expects these exact figures.

    ``sum_time`` is the sum of every CD and trigger timestamp (µs); it checks all times at once.
    """
    with open_recording(real("rosbag/ros2_evt3_640x480_event_camera_py_test_events_1.db3")) as r:
        rec = r.read_all()
    ev, tr = rec.events, rec.triggers
    assert int(np.count_nonzero(ev.p > 0)) == 125183 and int(np.count_nonzero(ev.p < 0)) == 218291
    assert int(ev.t.sum()) + int(tr.t.sum()) == 2885601049874
    assert int(np.count_nonzero(tr.kind % 2 == 0)) == 2078  # edge bit 0 (event_camera_py's p == 0)
    assert ev.t[0] == 7139845  # "first sensor time in data set" in the same test


@pytest.mark.real_data
def test_real_evt3_trigger_bag_matches_event_camera_codecs_checksums(real):
    """event_camera_codecs' decoder_test.cpp checksums for this bag (its times are in ns: ×1000)."""
    with open_recording(real("rosbag/ros2_evt3_1280x720_trigger_0.db3")) as r:
        rec = r.read_all()
    ev, tr = rec.events, rec.triggers
    assert int(ev.t.sum()) * 1000 == 1222326831810000
    assert int(ev.x.astype(np.int64).sum()) == 42078718 and int(ev.y.astype(np.int64).sum()) == 31656267
    assert int(np.count_nonzero(ev.p > 0)) == 41439
    assert int(tr.t.sum()) * 1000 == 29096982000
    assert int((tr.kind % 2).sum()) == 1 and int((tr.kind // 2).sum()) == 0  # edge and channel id sums


@pytest.mark.real_data
def test_real_libcaer_rollover_bag_matches_event_camera_codecs_checksums(real):
    """event_camera_codecs' libcaer_decode test: ns-time sum (mod 2**64), x, y and ON sums.

    evsort keeps µs (the ns time floored); the sub-µs part of every event's time is the
    packet's ``time_base % 1000``, added back here to compare the nanosecond sum.
    """
    path = real("rosbag/ros2_libcaer_640x480_rollover_0.db3")
    with open_recording(path) as r:
        ev = r.read_all().events
    con = sqlite3.connect(path)
    sub_us = 0
    for (blob,) in con.execute("SELECT data FROM messages ORDER BY timestamp, id"):
        m = parse_event_packet(blob)
        sub_us += (len(m["events"]) // 8) * (m["time_base"] % 1000)
    con.close()
    assert (int(ev.t.sum()) * 1000 + sub_us) % (1 << 64) == 15762826572202229126
    assert int(ev.x.astype(np.int64).sum()) == 111651612 and int(ev.y.astype(np.int64).sum()) == 82801007
    assert int(np.count_nonzero(ev.p > 0)) == 181908
    assert int(ev.t[0]) == 1702309120762236018 // 1000  # "first event in first packet"
