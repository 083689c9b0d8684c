"""ROS 2 bags (sqlite3 ``.db3``) carrying ``event_camera_msgs/msg/EventPacket``.

A rosbag2 sqlite file has a ``topics`` table (name, type, serialization) and a
``messages`` table (topic id, receive timestamp, CDR blob). The reader picks the
first topic of type ``event_camera_msgs/msg/EventPacket`` (or the ``topic``
argument), walks its messages in receive order with the standard ``sqlite3``
module, and decodes each message without ROS installed.

``EventPacket`` in CDR (little-endian, after the 4-byte encapsulation header;
fields aligned to their size relative to the payload start)::

    std_msgs/Header header   int32 sec, uint32 nanosec, string frame_id
    uint32 height, uint32 width
    uint64 seq, uint64 time_base
    string encoding
    bool   is_bigendian
    uint8[] events

Encodings:

* ``evt3`` — Prophesee EVT 3.0 words; the packets are one continuous stream, so
  the decoder state (time base, row, vector base) carries over from packet to
  packet. Decoded by the EVT 3.0 kernel of :mod:`evsort.inspection.io.evt3`
  (sensor time in µs; ``time_base`` is unused by this encoding). External
  trigger words become :class:`Triggers` (kind = 2 * channel + edge).
* ``libcaer`` — 8-byte records ``uint32 data`` (bit 1 polarity, bits 2-16 y,
  bits 17-31 x) and ``int32`` µs sensor time; a record's time is
  ``time_base`` (ns, host time of the driver start plus the sensor time's high
  bits) + 1000 × the low time, with one 2^31 µs roll-over added when the low
  time steps back inside a packet (the rule of ``event_camera_codecs``). evsort
  stores ``time // 1000`` µs.

Sensor size comes from the first message's ``width``/``height``. Errors name
the message (its ``id`` in the ``messages`` table) and the offset inside it.
"""

from __future__ import annotations

import sqlite3
import struct
from pathlib import Path
from typing import Iterator

import numba
import numpy as np

from ..errors import FormatError
from ..events import Events, RecordingChunk, Triggers
from .base import MAX_CHUNK_EVENTS, Reader, StreamInfo, register_reader

SQLITE_MAGIC = b"SQLite format 3\x00"
EVENT_PACKET = "event_camera_msgs/msg/EventPacket"
ENCODINGS = ("evt3", "libcaer")


class CdrError(ValueError):
    """A CDR blob that does not hold an EventPacket; ``offset`` is where parsing stopped."""

    def __init__(self, reason: str, offset: int):
        super().__init__(reason)
        self.offset = offset


def parse_event_packet(blob: bytes) -> dict:
    """Fields of a CDR-encoded ``EventPacket``; ``events`` is a memoryview into ``blob``."""
    if len(blob) < 4 or blob[0] != 0 or blob[1] not in (0, 1):
        raise CdrError("not a CDR message (bad encapsulation header)", 0)
    little = blob[1] == 1
    e = "<" if little else ">"
    base = 4
    pos = 0
    n = len(blob) - base

    def need(size: int, align: int) -> int:
        nonlocal pos
        pos = (pos + align - 1) // align * align
        if pos + size > n:
            raise CdrError(f"message ends inside a field ({size} bytes needed at {pos})", base + pos)
        start = base + pos
        pos += size
        return start

    def u32() -> int:
        return struct.unpack_from(e + "I", blob, need(4, 4))[0]

    def string() -> str:
        ln = u32()
        if ln > n:
            raise CdrError(f"string length {ln} larger than the message", base + pos - 4)
        s = need(ln, 1)
        return bytes(blob[s : s + max(ln - 1, 0)]).decode("utf-8", "replace")

    sec = struct.unpack_from(e + "i", blob, need(4, 4))[0]
    nsec = u32()
    frame_id = string()
    height = u32()
    width = u32()
    seq = struct.unpack_from(e + "Q", blob, need(8, 8))[0]
    time_base = struct.unpack_from(e + "Q", blob, need(8, 8))[0]
    encoding = string()
    is_bigendian = blob[need(1, 1)]
    ln = u32()
    s = need(ln, 1)
    return {
        "stamp_ns": sec * 1_000_000_000 + nsec, "frame_id": frame_id, "height": height, "width": width,
        "seq": seq, "time_base": time_base, "encoding": encoding, "is_bigendian": bool(is_bigendian),
        "events": memoryview(blob)[s : s + ln], "events_offset": s,
    }


@numba.njit(cache=True, nogil=True)
def decode_libcaer(buf, time_base_ns, t, x, y, p):
    """Decode one ``libcaer`` packet body (8-byte records) into the columns."""
    n = buf.shape[0] // 8
    tb_us = time_base_ns // 1000
    high = np.int64(0)
    last = np.int64(0)
    for i in range(n):
        o = i * 8
        d = np.int64(buf[o]) | (np.int64(buf[o + 1]) << 8) | (np.int64(buf[o + 2]) << 16) | (np.int64(buf[o + 3]) << 24)
        ts = (
            np.int64(buf[o + 4])
            | (np.int64(buf[o + 5]) << 8)
            | (np.int64(buf[o + 6]) << 16)
            | (np.int64(buf[o + 7]) << 24)
        )
        if ts >= 1 << 31:  # a signed int32 in the message
            ts -= 1 << 32
        if ts < last:
            high += np.int64(1) << 31
        last = ts
        t[i] = tb_us + high + ts
        x[i] = (d >> 17) & 0x7FFF
        y[i] = (d >> 2) & 0x7FFF
        p[i] = 1 if (d >> 1) & 1 else -1
    return n


def _connect(path) -> sqlite3.Connection:
    return sqlite3.connect(f"file:{Path(path).resolve()}?mode=ro", uri=True)


def event_topics(path) -> list[tuple[int, str, str]]:
    """(id, name, serialization) of the bag's EventPacket topics."""
    con = _connect(path)
    try:
        rows = con.execute(
            "SELECT id, name, serialization_format FROM topics WHERE type = ? ORDER BY id", (EVENT_PACKET,)
        ).fetchall()
    finally:
        con.close()
    return [(int(i), str(n), str(s)) for i, n, s in rows]


@register_reader
class Rosbag2Reader(Reader):
    """ROS 2 ``.db3`` bags of ``event_camera_msgs/msg/EventPacket`` (encodings ``evt3`` and ``libcaer``).

    Parameters
    ----------
    path : path-like
        The ``.db3`` file.
    repair : bool
        Drop events that break the event model instead of raising.
    topic : str, optional
        Topic name; by default the first EventPacket topic.
    chunk_events : int
        Upper bound on events per yielded chunk.
    """

    format = "rosbag2"
    extensions = (".db3",)
    description = "ROS 2 bag (sqlite3) of event_camera_msgs/EventPacket (evt3, libcaer)"
    has_magic = True

    def __init__(self, path, *, repair: bool = False, topic: str | None = None, chunk_events: int = MAX_CHUNK_EVENTS):
        super().__init__(path, repair=repair)
        self.chunk_events = max(1 << 12, int(chunk_events))
        with open(self.path, "rb") as f:
            if f.read(16) != SQLITE_MAGIC:
                raise self.error("not an sqlite3 file (no 'SQLite format 3' signature)", offset=0)
        try:
            topics = event_topics(self.path)
            if not topics:
                raise self.error(f"the bag has no topic of type {EVENT_PACKET}")
            chosen = [t for t in topics if topic is None or t[1] == topic]
            if not chosen:
                raise self.error(f"no EventPacket topic {topic!r}; the bag has {', '.join(t[1] for t in topics)}")
            self.topic_id, self.topic, ser = chosen[0]
            if ser != "cdr":
                raise self.error(f"topic {self.topic} uses serialization {ser!r}; only cdr is read")
            con = _connect(self.path)
            try:
                n_msgs = con.execute("SELECT COUNT(*) FROM messages WHERE topic_id = ?", (self.topic_id,)).fetchone()[0]
                first = con.execute("SELECT id, data FROM messages WHERE topic_id = ? ORDER BY timestamp, id LIMIT 1",
                                    (self.topic_id,)).fetchone()
            finally:
                con.close()
        except (sqlite3.Error, UnicodeDecodeError) as e:
            raise self.error(f"cannot read the bag's sqlite tables: {e}") from None
        if first is None:
            raise self.error(f"topic {self.topic} has no messages")
        msg = self._parse(first[0], first[1])
        self.encoding = msg["encoding"]
        if self.encoding not in ENCODINGS:
            raise self.error(f"EventPacket encoding {self.encoding!r} is not supported (only {', '.join(ENCODINGS)})")
        meta = {"topic": self.topic, "encoding": self.encoding, "frame_id": msg["frame_id"], "messages": int(n_msgs),
                "other_event_topics": [t[1] for t in topics if t[0] != self.topic_id]}
        streams = ["events", "triggers"] if self.encoding == "evt3" else ["events"]
        self.info = StreamInfo(str(self.path), self.format, int(msg["width"]), int(msg["height"]), streams, meta)

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        if not head.startswith(SQLITE_MAGIC):
            return False
        try:
            return bool(event_topics(path))
        except (sqlite3.Error, UnicodeDecodeError):
            return False

    def _parse(self, msg_id, blob) -> dict:
        if not isinstance(msg_id, int) or not isinstance(blob, (bytes, bytearray, memoryview)):
            raise self.error(f"messages row {msg_id!r} has no id or no data blob (damaged sqlite file?)")
        try:
            msg = parse_event_packet(blob)
        except CdrError as e:
            raise self.error(f"message {msg_id}: {e} (at byte {e.offset} of the message)") from None
        if msg["is_bigendian"]:
            raise self.error(f"message {msg_id}: big-endian event payloads are not supported")
        return msg

    def _messages(self) -> Iterator[tuple[int, dict]]:
        """(id, parsed message) in receive order; from the seek point's message on after :meth:`resume_at`."""
        con = _connect(self.path)
        start = getattr(self, "_start_message", None)
        try:
            if start is None:
                cur = con.execute(
                    "SELECT id, data FROM messages WHERE topic_id = ? ORDER BY timestamp, id", (self.topic_id,)
                )
            else:
                cur = con.execute(
                    "SELECT id, data FROM messages WHERE topic_id = ? AND (timestamp > ? OR (timestamp = ? AND "
                    "id >= ?)) ORDER BY timestamp, id", (self.topic_id, start[1], start[1], start[0]))
            for msg_id, blob in cur:
                msg = self._parse(msg_id, blob)
                yield msg_id, msg
        except (sqlite3.Error, UnicodeDecodeError) as e:
            raise self.error(f"cannot read messages: {e}") from None
        finally:
            con.close()

    # seeking: a token is a message id; for evt3 also a restart word in it and the decoder state there ----
    def resume_at(self, token: int) -> None:
        token = int(token)
        msg_id = token & ((1 << _TOKEN_MESSAGE_BITS) - 1) if self.encoding == "evt3" else token
        try:
            con = _connect(self.path)
            try:
                row = con.execute("SELECT timestamp FROM messages WHERE id = ? AND topic_id = ?",
                                  (msg_id, self.topic_id)).fetchone()
            finally:
                con.close()
        except (sqlite3.Error, OverflowError) as e:
            raise self.error(f"cannot look up seek point {token}: {e}") from None
        if token < 0 or row is None:
            raise self.error(f"seek point {token} lies outside the messages of topic {self.topic}")
        self._start_message = (msg_id, int(row[0]))
        self._start_token = token

    def _chunks(self) -> Iterator[RecordingChunk]:
        if self.encoding == "evt3":
            yield from self._evt3_chunks()
        else:
            yield from self._libcaer_chunks()

    def _check(self, msg_id: int, msg: dict) -> None:
        if msg["encoding"] != self.encoding:
            raise self.error(f"message {msg_id}: encoding changes from {self.encoding!r} to {msg['encoding']!r}")

    def _libcaer_chunks(self) -> Iterator[RecordingChunk]:
        w, h = self.width, self.height
        parts: list[Events] = []
        n = 0
        first_msg = None
        points: list[tuple[int, int]] = []  # messages whose first event is later than all before them
        t_before = None
        for msg_id, msg in self._messages():
            self._check(msg_id, msg)
            body = np.frombuffer(msg["events"], np.uint8)
            if body.shape[0] % 8:
                raise self.error(
                    f"message {msg_id}: libcaer payload of {body.shape[0]} bytes is not a whole number of 8-byte events"
                )
            k = body.shape[0] // 8
            t = np.empty(k, np.int64)
            x = np.empty(k, np.uint16)
            y = np.empty(k, np.uint16)
            p = np.empty(k, np.int8)
            decode_libcaer(body, np.int64(msg["time_base"]), t, x, y, p)
            if k and (t_before is None or t[0] > t_before):
                points.append((int(t[0]), msg_id))  # each message decodes on its own: any can start a seek
            if k:
                t_before = int(t[-1])
            parts.append(Events(t, x, y, p, w, h))
            first_msg = msg_id if first_msg is None else first_msg
            n += k
            if n >= self.chunk_events:
                yield RecordingChunk(Events.concatenate(parts, w, h), extra=_extra(first_msg, points))
                parts, n, first_msg, points = [], 0, None, []
        if parts:
            yield RecordingChunk(Events.concatenate(parts, w, h), extra=_extra(first_msg, points))

    def _evt3_chunks(self) -> Iterator[RecordingChunk]:
        from ._prophesee_raw import new_state
        from .evt3 import Evt3Reader, decode_evt3

        w, h = self.width, self.height
        state = new_state()
        token = getattr(self, "_start_token", None)
        first_word = 0
        if token is not None:  # the restart word in the first message, with the decoder state there
            first_word = (token >> _TOKEN_MESSAGE_BITS) & ((1 << _TOKEN_WORD_BITS) - 1)
            Evt3Reader._resume_state(token >> (_TOKEN_MESSAGE_BITS + _TOKEN_WORD_BITS), state)
        points: list[tuple[int, int]] = []
        cap = self.chunk_events
        tcap = 1 << 12

        def fresh():
            return (np.empty(cap, np.int64), np.empty(cap, np.uint16), np.empty(cap, np.uint16), np.empty(cap, np.int8),
                    np.empty(tcap, np.int64), np.empty(tcap, np.int16))

        t, x, y, p, tt, tk = fresh()
        n = nt = 0
        first_msg = None
        for msg_id, msg in self._messages():
            self._check(msg_id, msg)
            raw = msg["events"]
            if len(raw) % 2:
                raise self.error(
                    f"message {msg_id}: evt3 payload of {len(raw)} bytes is not a whole number of 16-bit words"
                )
            words = np.frombuffer(raw, "<u2")
            first_msg = msg_id if first_msg is None else first_msg
            start, first_word = first_word, 0
            point = _evt3_point(msg_id, words, start, state) if start == 0 else None
            if point is not None:
                points.append(point)
            while start < words.shape[0]:
                k, kt, start = decode_evt3(words, start, state, t[n:], x[n:], y[n:], p[n:], tt[nt:], tk[nt:])
                n += k
                nt += kt
                if start < words.shape[0] or n > cap - 12 * 64:
                    yield RecordingChunk(
                        Events(t[:n], x[:n], y[:n], p[:n], w, h),
                        triggers=Triggers(tt[:nt], tk[:nt]) if nt else None,
                        extra=_extra(first_msg, points),
                    )
                    t, x, y, p, tt, tk = fresh()
                    n = nt = 0
                    first_msg = msg_id
                    points = []
        if n or nt:
            yield RecordingChunk(Events(t[:n], x[:n], y[:n], p[:n], w, h),
                                 triggers=Triggers(tt[:nt], tk[:nt]) if nt else None, extra=_extra(first_msg, points))

    def _raise_at(self, chunk: RecordingChunk, reason: str, index: int):
        ev = chunk.events
        m = chunk.extra.get("message")
        where = f"topic {self.topic}, from message {m}, event {index} of the chunk: " if m is not None else ""
        raise FormatError(self.path, f"{where}{reason} (t={int(ev.t[index])} us, x={int(ev.x[index])}, "
                          f"y={int(ev.y[index])}, sensor {ev.width}x{ev.height}); use --repair to drop such events")


#: bits of an evt3 seek token: the message id, then the restart word in the message, then the decoder state
_TOKEN_MESSAGE_BITS = 24
_TOKEN_WORD_BITS = 12


def _extra(first_msg, points: list[tuple[int, int]]) -> dict:
    pts = np.array(points, np.int64).reshape(-1, 2)
    return {"message": first_msg, "resume_points": (pts[:, 0], pts[:, 1])}


def _evt3_point(msg_id: int, words: np.ndarray, start: int, state: np.ndarray) -> tuple[int, int] | None:
    """A seek point in one message of an evt3 stream: ``(time, token)``, or None when it has none that fits.

    The restart word is one where the EVT 3.0 reader's files restart too (a fresh time
    high followed by a vector base); it must lie in the first 2**12 words of the
    message, whose id must fit 24 bits, for the token to hold them and the state.
    """
    from .evt3 import Evt3Reader

    k, t, high = Evt3Reader.resume_kernel(words, start, state)
    if k < 0 or k >= 1 << _TOKEN_WORD_BITS or msg_id >= 1 << _TOKEN_MESSAGE_BITS or msg_id < 0:
        return None
    state_bits = int(high) << (_TOKEN_MESSAGE_BITS + _TOKEN_WORD_BITS)
    return int(t), int(msg_id) | (int(k) << _TOKEN_MESSAGE_BITS) | state_bits
