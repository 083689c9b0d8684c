"""iniVation / cAER AEDAT 3.1 (and 3.0) recordings: polarity, frames, IMU, triggers.

An AEDAT 3.x file is a block of ``#`` header lines from ``#!AER-DAT3.1`` to
``#!END-HEADER``, then event packets. Every packet starts with a 28-byte
little-endian header::

    int16 eventType      int16 eventSource   int32 eventSize    int32 eventTSOffset
    int32 eventTSOverflow int32 eventCapacity int32 eventNumber  int32 eventValid

followed by ``eventNumber * eventSize`` bytes of events of that one type (in
files the capacity equals the number). A full timestamp is
``eventTSOverflow << 31 | ts`` (the 32-bit signed counter wraps after 31 bits).

Event types read here (layouts from the AEDAT 3.1 specification):

* 0 special — ``uint32 data`` (bit 0 valid, bits 1-7 type, bits 8-31 data),
  ``int32 ts``; types 2, 3, 4 (external input rising / falling edge, pulse)
  and 5+ become :class:`Triggers` with ``kind`` = the type; others are counted.
* 1 polarity — ``uint32 data`` (bit 0 valid, bit 1 polarity (1 = ON), bits 2-16
  y, bits 17-31 x), ``int32 ts``. Rows count from the top, as cAER writes them.
* 2 frame — ``uint32 info`` (bit 0 valid, bits 1-3 colour channels), four
  ``int32`` timestamps (frame start/end, exposure start/end), ``int32 lengthX,
  lengthY, positionX, positionY``, then ``uint16`` pixels row by row. A frame's
  time is its exposure start, its exposure the exposure span; an ROI frame is
  placed in a full-sensor image.
* 3 IMU6 / 4 IMU9 — ``uint32 info``, ``int32 ts``, ``float32`` accel x/y/z [g],
  gyro x/y/z [°/s], temperature [°C] (IMU9 adds a compass, ignored).

Invalid events (valid bit clear) are skipped and counted, as are packets of
other types. The sensor size comes from the ``#Source N: NAME`` header line;
for an unknown camera it is the largest address seen plus one (an extra pass).
"""

from __future__ import annotations

import re
import struct
from pathlib import Path
from typing import Iterator

import numba
import numpy as np

from ..events import Events, Frames, Imu, RecordingChunk, Triggers
from .base import MAX_CHUNK_EVENTS, Reader, StreamInfo, register_reader

MAGICS = (b"#!AER-DAT3.1", b"#!AER-DAT3.0")
_END = b"#!END-HEADER"
PACKET_HEADER = struct.Struct("<hhiiiiii")

SPECIAL, POLARITY, FRAME, IMU6, IMU9 = 0, 1, 2, 3, 4

# camera name patterns of ``#Source`` lines → sensor size; first match wins
_SOURCES: tuple[tuple[str, int, int], ...] = (
    (r"DVXplorer[ _-]?Lite|DVXLITE", 320, 240),
    (r"DVXplorer|DVXPLORER", 640, 480),
    (r"DAVIS640|Davis640", 640, 480),
    (r"DAVIS346|Davis346", 346, 260),
    (r"DAVIS240|Davis240", 240, 180),
    (r"DAVIS208", 208, 192),
    (r"DAVIS128", 128, 128),
    (r"DVS128", 128, 128),
)


@numba.njit(cache=True, nogil=True)
def _decode_polarity(buf, event_size, ts_overflow, t, x, y, p, idx):
    """Valid polarity events of one packet body; returns (count, invalid count)."""
    n = buf.shape[0] // event_size
    high = np.int64(ts_overflow) << 31
    k = 0
    bad = 0
    for i in range(n):
        o = i * event_size
        d = (
            np.uint32(buf[o])
            | (np.uint32(buf[o + 1]) << 8)
            | (np.uint32(buf[o + 2]) << 16)
            | (np.uint32(buf[o + 3]) << 24)
        )
        if (d & 1) == 0:
            bad += 1
            continue
        ts = (
            np.int64(buf[o + 4])
            | (np.int64(buf[o + 5]) << 8)
            | (np.int64(buf[o + 6]) << 16)
            | (np.int64(buf[o + 7] & 0x7F) << 24)
        )
        t[k] = high | ts
        y[k] = (d >> 2) & 0x7FFF
        x[k] = (d >> 17) & 0x7FFF
        p[k] = 1 if (d & 2) else -1
        idx[k] = i
        k += 1
    return k, bad


def _source_size(lines: list[str]) -> tuple[str | None, int, int]:
    for line in lines:
        m = re.match(r"#-?Source (\d+):\s*(.*)", line)
        if m:
            name = m.group(2).strip()
            for pat, w, h in _SOURCES:
                if re.search(pat, name):
                    return name, w, h
            return name, 0, 0
    return None, 0, 0


@register_reader
class Aedat3Reader(Reader):
    """cAER AEDAT 3.1 / 3.0: polarity events, APS frames, IMU6/IMU9 samples and external triggers.

    Parameters
    ----------
    path : path-like
        The recording.
    repair : bool
        Drop events that break the event model instead of raising.
    chunk_events : int
        Upper bound on polarity events per yielded chunk.
    """

    format = "aedat3"
    extensions = (".aedat", ".aedat3")
    description = "iniVation AEDAT 3.1/3.0 (events, frames, IMU, triggers)"
    has_magic = True

    def __init__(self, path, *, repair: bool = False, chunk_events: int = MAX_CHUNK_EVENTS):
        super().__init__(path, repair=repair)
        self.chunk_events = max(1, int(chunk_events))
        with open(self.path, "rb") as f:
            head = f.read(1 << 20)
        if not head.startswith(MAGICS):
            raise self.error("not an AEDAT 3.x file (first line is not '#!AER-DAT3.1')", offset=0)
        lines, pos = [], 0
        while True:
            end = head.find(b"\n", pos)
            if end < 0 or head[pos : pos + 1] != b"#":
                raise self.error("header has no '#!END-HEADER' line", offset=pos)
            line = head[pos : end + 1].rstrip(b"\r\n")
            lines.append(line.decode("latin-1"))
            pos = end + 1
            if line.startswith(_END):
                break
        self.data_offset = pos
        self.file_size = self.path.stat().st_size
        self.version = lines[0][len("#!AER-DAT") :]
        source, w, h = _source_size(lines)
        self._counts = {"invalid_events": 0, "skipped_packets": 0, "special_other": 0}
        types = self._scan(need_size=(w == 0 or h == 0))
        if w == 0 or h == 0:
            w, h = self._max_xy[0] + 1, self._max_xy[1] + 1
            size_from = "largest address seen + 1"
        else:
            size_from = "header source line"
        streams = ["events"]
        if FRAME in types:
            streams.append("frames")
        if IMU6 in types or IMU9 in types:
            streams.append("imu")
        if SPECIAL in types:
            streams.append("triggers")
        meta = {"aedat_version": self.version, "source": source or "", "sensor_size_from": size_from,
                "header": "\n".join(lines)[:4000]}
        self.info = StreamInfo(str(self.path), self.format, w, h, streams, meta)

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        return head.startswith(MAGICS)

    # packet walking -----------------------------------------------------------------
    def _headers(self, f, start: int | None = None) -> Iterator[tuple[int, tuple]]:
        """(offset, header fields) of each packet from ``start`` (a packet's offset) on; checks each body fits."""
        off = self.data_offset if start is None else start
        while off < self.file_size:
            f.seek(off)
            raw = f.read(PACKET_HEADER.size)
            if len(raw) < PACKET_HEADER.size:
                raise self.error(
                    f"file ends inside a packet header ({len(raw)} of 28 bytes); truncated file", offset=off
                )
            h = PACKET_HEADER.unpack(raw)
            etype, _src, esize, tsoff, _ovf, cap, num, _valid = h
            if esize <= 0 or num < 0 or cap < num or not (0 <= tsoff < max(esize, 1)):
                raise self.error(
                    f"corrupt packet header (type {etype}, event size {esize}, number {num}, capacity {cap}, ts "
                    f"offset {tsoff})",
                    offset=off,
                )
            body = esize * num
            if off + PACKET_HEADER.size + body > self.file_size:
                raise self.error(
                    f"file ends inside a packet of {num} type-{etype} events ({body} bytes); truncated file", offset=off
                )
            yield off, h
            off += PACKET_HEADER.size + body

    def _scan(self, need_size: bool) -> set[int]:
        """Walk the packet headers once: event types present, and the largest address if asked."""
        types: set[int] = set()
        mx = my = -1
        with open(self.path, "rb") as f:
            for off, h in self._headers(f):
                types.add(h[0])
                if need_size and h[0] == POLARITY and h[6]:
                    f.seek(off + PACKET_HEADER.size)
                    d = np.frombuffer(f.read(h[2] * h[6]), np.uint8).reshape(h[6], h[2])[:, :4].copy().view("<u4")[:, 0]
                    d = d[(d & 1) == 1]
                    if len(d):
                        mx = max(mx, int(((d >> 17) & 0x7FFF).max()))
                        my = max(my, int(((d >> 2) & 0x7FFF).max()))
        self._max_xy = (max(mx, 0), max(my, 0))
        return types

    # seeking: a token is the byte offset of a polarity packet ---------------------------
    def resume_at(self, token: int) -> None:
        if not self.data_offset <= int(token) < self.file_size:
            raise self.error(f"seek point at byte {int(token)} lies outside the packets")
        self._start_offset = int(token)

    # streaming ----------------------------------------------------------------------
    def _chunks(self) -> Iterator[RecordingChunk]:
        w, h = self.width, self.height
        # seek points: polarity packets whose first event is later than every event before them
        points: list[tuple[int, int]] = []
        t_last = None
        for k in self._counts:
            self._counts[k] = 0
        ev_parts: list[Events] = []
        off_parts: list[np.ndarray] = []
        frames: list[tuple[int, np.ndarray, int]] = []
        imu_parts: list[np.ndarray] = []
        trig: list[tuple[int, int]] = []
        n_pending = 0
        first_offset = None

        def flush():
            nonlocal ev_parts, off_parts, frames, imu_parts, trig, n_pending, first_offset, points
            chunks = []
            events = Events.concatenate(ev_parts, w, h)
            fr = None
            if frames:
                shapes = {img.shape for _, img, _ in frames}
                if len(shapes) == 1:
                    fr = Frames(np.array([f[0] for f in frames]), np.stack([f[1] for f in frames]),
                                np.array([f[2] for f in frames]))
                else:  # mixed grey/colour frames: one chunk per frame beside the events
                    for ft, img, fe in frames:
                        chunks.append(
                            RecordingChunk(
                                Events.empty(w, h),
                                frames=Frames(np.array([ft]), img[None], np.array([fe])),
                                extra={"byte_offset": first_offset},
                            )
                        )
            imu = None
            if imu_parts:
                a = np.concatenate(imu_parts)
                imu = Imu(a[:, 0].astype(np.int64), a[:, 1:4], a[:, 4:7], a[:, 7].astype(np.float32))
            tr = (
                Triggers(np.array([x[0] for x in trig], np.int64), np.array([x[1] for x in trig], np.int16))
                if trig
                else None
            )
            offsets = np.concatenate(off_parts) if off_parts else np.empty(0, np.int64)
            pts = np.array(points, np.int64).reshape(-1, 2)
            extra = {"byte_offset": first_offset, "offsets": offsets, "resume_points": (pts[:, 0], pts[:, 1])}
            out = [RecordingChunk(events, fr, imu, tr, extra=extra)] + chunks
            ev_parts, off_parts, frames, imu_parts, trig, n_pending, first_offset = [], [], [], [], [], 0, None
            points = []
            return out

        with open(self.path, "rb") as f:
            for off, hdr in self._headers(f, getattr(self, "_start_offset", None)):
                etype, _src, esize, tsoff, ovf, _cap, num, _valid = hdr
                if first_offset is None:
                    first_offset = off
                body_off = off + PACKET_HEADER.size
                if etype == POLARITY:
                    if esize < 8:
                        raise self.error(f"polarity packet with {esize}-byte events (need 8)", offset=off)
                    step = self.chunk_events
                    for start in range(0, num, step):
                        cnt = min(step, num - start)
                        f.seek(body_off + start * esize)
                        buf = np.frombuffer(f.read(cnt * esize), np.uint8)
                        t = np.empty(cnt, np.int64)
                        x = np.empty(cnt, np.uint16)
                        y = np.empty(cnt, np.uint16)
                        p = np.empty(cnt, np.int8)
                        idx = np.empty(cnt, np.int64)
                        k, bad = _decode_polarity(buf, esize, ovf, t, x, y, p, idx)
                        self._counts["invalid_events"] += int(bad)
                        if k and start == 0 and (t_last is None or t[0] > t_last):
                            points.append((int(t[0]), off))
                        if k:
                            t_last = int(t[k - 1])
                        if first_offset is None:
                            first_offset = body_off + start * esize
                        ev_parts.append(Events(t[:k], x[:k], y[:k], p[:k], w, h))
                        off_parts.append(body_off + (start + idx[:k]) * esize)
                        n_pending += k
                        if n_pending >= self.chunk_events:
                            yield from flush()
                    continue
                f.seek(body_off)
                body = f.read(esize * num)
                need = {SPECIAL: 8, FRAME: 36}.get(etype, 0)
                if esize < need:
                    raise self.error(f"type-{etype} packet with {esize}-byte events (need {need})", offset=off)
                if etype == SPECIAL:
                    self._specials(body, esize, ovf, trig)
                elif etype == FRAME:
                    self._frames(body, esize, ovf, num, w, h, frames, off)
                elif etype in (IMU6, IMU9):
                    if esize < 36:
                        raise self.error(f"IMU packet with {esize}-byte events (need 36)", offset=off)
                    rec = np.frombuffer(body, np.uint8).reshape(num, esize)
                    info = rec[:, :4].copy().view("<u4")[:, 0]
                    ts = rec[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64) | (np.int64(ovf) << 31)
                    vals = rec[:, 8:36].copy().view("<f4")
                    ok = (info & 1) == 1
                    self._counts["invalid_events"] += int(np.count_nonzero(~ok))
                    a = np.empty((int(ok.sum()), 8), np.float64)
                    a[:, 0] = ts[ok]
                    a[:, 1:8] = vals[ok]
                    imu_parts.append(a)
                else:
                    self._counts["skipped_packets"] += 1
            if ev_parts or frames or imu_parts or trig:
                yield from flush()
        self.info.metadata.update(self._counts)

    def _raise_at(self, chunk: RecordingChunk, reason: str, index: int):
        offs = chunk.extra.get("offsets")
        if offs is None or index >= len(offs):
            super()._raise_at(chunk, reason, index)
        ev = chunk.events
        raise self.error(f"{reason} (t={int(ev.t[index])} us, x={int(ev.x[index])}, y={int(ev.y[index])}, "
                         f"sensor {ev.width}x{ev.height}); use --repair to drop such events", offset=int(offs[index]))

    def _specials(self, body: bytes, esize: int, ovf: int, trig: list) -> None:
        rec = np.frombuffer(body, np.uint8).reshape(-1, esize)
        d = rec[:, :4].copy().view("<u4")[:, 0]
        ts = rec[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64) | (np.int64(ovf) << 31)
        kind = (d >> 1) & 0x7F
        valid = (d & 1) == 1
        self._counts["invalid_events"] += int(np.count_nonzero(~valid))
        is_trig = valid & (kind >= 2)
        self._counts["special_other"] += int(np.count_nonzero(valid & ~is_trig))
        trig.extend(zip(ts[is_trig].tolist(), kind[is_trig].tolist()))

    def _frames(self, body: bytes, esize: int, ovf: int, num: int, w: int, h: int, out: list, off: int) -> None:
        high = int(ovf) << 31
        for i in range(num):
            o = i * esize
            info, _fs, _fe, es, ee, lx, ly, px, py = struct.unpack_from("<Iiiiiiiii", body, o)
            if not info & 1:
                self._counts["invalid_events"] += 1
                continue
            ch = (info >> 1) & 0x7
            npix = lx * ly * ch
            if ch == 0 or lx < 0 or ly < 0 or 36 + 2 * npix > esize or px < 0 or py < 0 or px + lx > w or py + ly > h:
                raise self.error(
                    f"frame {i} of the packet has an impossible geometry ({lx}x{ly}+{px}+{py}, {ch} channels, sensor "
                    f"{w}x{h})",
                    offset=off,
                )
            pix = np.frombuffer(body, "<u2", npix, o + 36).reshape(ly, lx, ch)
            img = np.zeros((h, w, ch) if ch > 1 else (h, w), np.uint16)
            if ch > 1:
                img[py : py + ly, px : px + lx] = pix
            else:
                img[py : py + ly, px : px + lx] = pix[:, :, 0]
            out.append((high | es, img, ee - es))
