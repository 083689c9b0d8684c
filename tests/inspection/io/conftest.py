"""Builders of hand-made recordings that several test files of this folder use (as fixtures:
test files cannot import each other)."""

from __future__ import annotations

import sqlite3
import struct
from types import SimpleNamespace

import pytest

from evsort.inspection.io.rosbag2 import EVENT_PACKET


def _cdr_packet(encoding: str, events: bytes, width=640, height=480, time_base=0, frame_id="cam") -> bytes:
    out = bytearray(b"\x00\x01\x00\x00")

    def align(n):
        while (len(out) - 4) % n:
            out.append(0)

    def string(s):
        b = s.encode() + b"\x00"
        align(4)
        out.extend(struct.pack("<I", len(b)) + b)

    out.extend(struct.pack("<iI", 100, 200))
    string(frame_id)
    align(4)
    out.extend(struct.pack("<II", height, width))
    align(8)
    out.extend(struct.pack("<QQ", 7, time_base))
    string(encoding)
    out.append(0)
    align(4)
    out.extend(struct.pack("<I", len(events)) + events)
    return bytes(out)


def _bag(path, blobs, msg_type=EVENT_PACKET):
    con = sqlite3.connect(path)
    con.execute("CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL, "
                "serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL)")
    con.execute(
        "CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL, data "
        "BLOB NOT NULL)"
    )
    con.execute("INSERT INTO topics VALUES (1, '/events', ?, 'cdr', '')", (msg_type,))
    for i, b in enumerate(blobs):
        con.execute("INSERT INTO messages(topic_id, timestamp, data) VALUES (1, ?, ?)", (1000 + i, b))
    con.commit()
    con.close()



@pytest.fixture
def rosbag():
    """``rosbag.packet(encoding, events, ...)``: a CDR-serialised ``event_camera_msgs/EventPacket``;
    ``rosbag.write(path, blobs, msg_type=...)``: a ROS 2 bag (sqlite) holding those messages on ``/events``."""
    return SimpleNamespace(packet=_cdr_packet, write=_bag)
