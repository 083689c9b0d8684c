"""Writer of AEDAT 4.0 files that dv-processing's ``MonoCameraRecording`` reads.

Streams get dv's usual ids and names: 0 ``events``, 1 ``frames``, 2 ``imu``,
3 ``triggers``. The header is written first and declares all four, so a file
cut off mid-recording stays readable up to its last complete packet; closing
(also when leaving a ``with`` block through an exception) appends the file
data table and rewrites the header in place with the table's position and
only the streams that were actually written.
"""

from __future__ import annotations

import struct
from array import array

import numpy as np

from ...errors import FormatError
from ...events import Events, RecordingChunk
from ..base import Writer, register_writer
from ._codec import COMPRESSION_NAMES, Compressor, compression_code
from ._schema import (
    DATA_TABLE_DTYPE,
    encode_data_table,
    encode_events,
    encode_frame,
    encode_header,
    encode_imu,
    encode_triggers,
)
from .fastpath._info import StreamDecl, build_info
from .reader import MAGIC

#: events per EVTS packet (512 KiB uncompressed)
PACKET_EVENTS = 1 << 15
#: IMU samples or triggers per packet
PACKET_SAMPLES = 4096
_STREAM_IDS = {"events": 0, "frames": 1, "imu": 2, "triggers": 3}
_TYPES = {"events": "EVTS", "frames": "FRME", "imu": "IMUS", "triggers": "TRIG"}
#: room left in the header for the final stream description
_HEADER_SLACK = 512


@register_writer
class Aedat4Writer(Writer):
    """Write events, frames, IMU samples and triggers as AEDAT 4.0.

    Parameters
    ----------
    path : str or os.PathLike
        Output file (``.aedat4``).
    width, height : int
        Sensor size (also the frame size unless frames say otherwise).
    metadata : dict, optional
        ``camera`` (the source name dv shows, e.g. ``"DAVIS346_00000002"``) and
        ``ts_offset_us`` are written to the stream description when given.
    compression : str
        ``"lz4"`` (default), ``"lz4_high"``, ``"zstd"``, ``"zstd_high"`` or ``"none"``.
    packet_events : int
        Events per packet.
    """

    format = "aedat4"
    extensions = (".aedat4",)
    description = "AEDAT 4.0 (iniVation DV), LZ4 compressed; readable by dv-processing"
    streams = ("events", "frames", "imu", "triggers")

    def __init__(
        self,
        path,
        width: int,
        height: int,
        *,
        metadata: dict | None = None,
        compression: str = "lz4",
        packet_events: int = PACKET_EVENTS,
    ):
        super().__init__(path, width, height, metadata=metadata)
        if not (0 < self.width <= 32767 and 0 < self.height <= 32767):
            raise FormatError(
                self.path, f"AEDAT4 stores sensor sizes of 1..32767 pixels; got {self.width}x{self.height}"
            )
        try:
            self._code = compression_code(compression)
        except ValueError as e:
            raise FormatError(self.path, str(e)) from None
        if packet_events < 1:
            raise ValueError("packet_events must be positive")
        self._packet_events = int(packet_events)
        self._compress = Compressor(self._code)
        self._camera = str(self.metadata.get("camera") or "evsort")
        ts = self.metadata.get("ts_offset_us")
        self._ts_offset = int(ts) if isinstance(ts, (int, np.integer)) else None
        self._used: set[str] = {"events"}
        self._frame_size: tuple[int, int] | None = None
        # per packet: payload offset, stream id, size, elements, first and last timestamp
        self._table = array("q")
        self._closed = True
        info = build_info(self._decls(set(self.streams)))
        first = encode_header(self._code, -1, info)
        self._header_size = len(first) + _HEADER_SLACK
        try:
            self._f = open(self.path, "wb")
        except OSError as e:
            raise FormatError(self.path, f"cannot create: {e.strerror or e}") from None
        self._closed = False
        self._f.write(MAGIC + encode_header(self._code, -1, info, self._header_size))
        self._pos = len(MAGIC) + self._header_size

    def _decls(self, used: set[str]) -> list[StreamDecl]:
        out = []
        comp = COMPRESSION_NAMES[self._code]
        for name in self.streams:
            if name not in used:
                continue
            w = h = None
            if name == "events":
                w, h = self.width, self.height
            elif name == "frames":
                w, h = self._frame_size or (self.width, self.height)
            out.append(StreamDecl(_STREAM_IDS[name], _TYPES[name], name, w, h, self._camera, self._ts_offset, comp))
        return out

    # writing -----------------------------------------------------------------------
    def write(self, chunk: RecordingChunk | Events) -> None:
        """Append a chunk's events (in their order) and side streams (placed among the event packets by time)."""
        if self._closed:
            raise ValueError("write to a closed AEDAT4 writer")
        if isinstance(chunk, Events):
            chunk = RecordingChunk(events=chunk)
        packets: list[tuple[int, int, str, bytearray, int, int]] = []  # (t0, order, stream, buffer, n, t1)
        ev = chunk.events
        if len(ev):
            if int(ev.x.max()) >= self.width or int(ev.y.max()) >= self.height:
                i = int(np.argmax((ev.x >= self.width) | (ev.y >= self.height)))
                raise FormatError(
                    self.path,
                    f"event at x={int(ev.x[i])}, y={int(ev.y[i])} lies outside the {self.width}x{self.height} sensor "
                    "being written",
                )
            for a in range(0, len(ev), self._packet_events):
                b = min(a + self._packet_events, len(ev))
                buf = encode_events(ev.t[a:b], ev.x[a:b], ev.y[a:b], ev.p[a:b])
                packets.append((int(ev.t[a]), len(packets), "events", buf, b - a, int(ev.t[b - 1])))
        if chunk.frames is not None and len(chunk.frames):
            self._frames(chunk, packets)
        if chunk.imu is not None and len(chunk.imu):
            im = chunk.imu
            for a in range(0, len(im), PACKET_SAMPLES):
                s = slice(a, a + PACKET_SAMPLES)
                temp = None if im.temperature is None else np.asarray(im.temperature)[s]
                buf = encode_imu(im.t[s], im.accel[s], im.gyro[s], temp)
                packets.append((int(im.t[s][0]), len(packets), "imu", buf, len(im.t[s]), int(im.t[s][-1])))
        if chunk.triggers is not None and len(chunk.triggers):
            tr = chunk.triggers
            for a in range(0, len(tr), PACKET_SAMPLES):
                s = slice(a, a + PACKET_SAMPLES)
                buf = encode_triggers(tr.t[s], tr.kind[s])
                packets.append((int(tr.t[s][0]), len(packets), "triggers", buf, len(tr.t[s]), int(tr.t[s][-1])))
        # event packets keep their order; a side packet goes before the first event packet that starts later
        ev_t0 = np.array([q[0] for q in packets if q[2] == "events"], np.int64)
        order = []
        for j, q in enumerate(packets):
            if q[2] == "events":
                order.append((q[1], 1, j))
            else:
                order.append((int(np.searchsorted(ev_t0, q[0], side="right")), 0, j))
        for _, _, j in sorted(order):
            t0, _, stream, buf, n, t1 = packets[j]
            self._write_packet(_STREAM_IDS[stream], buf, n, t0, t1)
            self._used.add(stream)

    def _frames(self, chunk: RecordingChunk, packets: list) -> None:
        fr = chunk.frames
        roi = chunk.extra.get("frame_roi")
        exposure = fr.exposure_us if fr.exposure_us is not None else np.zeros(len(fr), np.int64)
        for i in range(len(fr)):
            img = np.asarray(fr.images[i])
            position = (0, 0)
            if roi is not None:
                x0, y0, w, h = (int(v) for v in roi[i])
                if (x0, y0) != (0, 0) or (w, h) != img.shape[:2][::-1]:
                    img, position = img[y0 : y0 + h, x0 : x0 + w], (x0, y0)
            try:
                buf = encode_frame(img, int(fr.t[i]), int(exposure[i]), position)
            except ValueError as e:
                raise FormatError(self.path, f"frame {i} at t={int(fr.t[i])} us: {e}") from None
            if self._frame_size is None:
                full = fr.images[i].shape[:2]
                self._frame_size = (int(full[1]), int(full[0]))
            packets.append((int(fr.t[i]), len(packets), "frames", buf, 1, int(fr.t[i]) + int(exposure[i])))

    def _write_packet(self, sid: int, buf: bytearray, n: int, t0: int, t1: int) -> None:
        data = self._compress(buf)
        # header and payload in one call: a crash leaves no half-announced packet behind
        self._f.write(struct.pack("<ii", sid, len(data)) + data)
        # the table's ByteOffset points at the payload, past the 8-byte packet header
        self._table.extend((self._pos + 8, sid, len(data), n, t0, t1))
        self._pos += 8 + len(data)

    # closing -----------------------------------------------------------------------
    def close(self) -> None:
        """Append the file data table and finalise the header; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        f = self._f
        try:
            rows = (
                np.frombuffer(self._table, dtype=np.int64).reshape(-1, 6)
                if len(self._table)
                else np.zeros((0, 6), np.int64)
            )
            entries = np.zeros(rows.shape[0], dtype=DATA_TABLE_DTYPE)
            for j, name in enumerate(("byte_offset", "stream_id", "size", "num_elements", "t_start", "t_end")):
                entries[name] = rows[:, j]
            table_pos = self._pos
            f.write(self._compress(encode_data_table(entries)))
            info = build_info(self._decls(self._used))
            try:
                header = encode_header(self._code, table_pos, info, self._header_size)
            except ValueError:  # cannot happen with fewer streams; keep the full description then
                header = encode_header(
                    self._code, table_pos, build_info(self._decls(set(self.streams))), self._header_size
                )
            f.seek(len(MAGIC))
            f.write(header)
        finally:
            f.close()
