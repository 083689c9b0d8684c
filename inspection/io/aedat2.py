"""jAER AEDAT 2.0 (and 1.0) recordings: DVS128 and DAVIS address layouts.

An AEDAT 2.0 file is a block of ``#`` header lines (``#!AER-DAT2.0`` first,
``#End Of ASCII Header`` last when present) followed by big-endian pairs of
``int32 address, int32 timestamp`` (AEDAT 1.0: ``int16 address``). The header's
``# AEChip:`` line names the jAER chip class, which fixes both the address
layout and the sensor size.

Address layouts (bit numbers from 0), as jAER's extractors decode them:

* **DVS128** (``DVS128``, ``Tmpdiff128``, eDVS): bit 0 polarity (``1`` = OFF),
  bits 1-7 column, bits 8-14 row; bit 15 (or any higher bit) marks a sync /
  special event, reported as a trigger.
* **DAVIS** (``DAVIS240*``, ``Davis346*``, ...): bit 31 clear = DVS word with
  polarity at bit 11 (``1`` = ON), column at bits 12-21, row at bits 22-30; a DVS
  word with bit 10 set is an external-input event (a trigger, kind = bits 0-2).
  Bit 31 set is an APS ADC sample, or — when bits 10 and 11 are both set too —
  one of the seven words of an IMU sample (type code in bits 28-30, the signed
  16-bit value in bits 12-27).

Coordinates: jAER mirrors the raw column (``x = width - 1 - raw_x``) and keeps
the raw row with its origin at the *bottom* left. evsort's convention (that of
dv-processing and tonic) counts rows from the *top*, so the reader also turns
the row round: ``y = height - 1 - raw_y``. The picture then looks as jAER shows it.

Timestamps are 32-bit microsecond counters; a step back of more than 2^31 µs is
taken as a wrap and unwrapped to a monotonic int64 timeline. Smaller steps back
are left for the base reader to report (or drop with ``--repair``).

APS samples are skipped and counted in ``info.metadata["aps_words_skipped"]``
(frames are not rebuilt from AEDAT 2.0 sample words).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Iterator

import numba
import numpy as np

from ..events import Events, Imu, RecordingChunk, Triggers
from .base import MAX_CHUNK_EVENTS, Reader, StreamInfo, register_reader
from .seek_points import RECORD_TOKEN_BITS, record_token, row_points

MAGIC_2 = b"#!AER-DAT2.0"
MAGIC_1 = b"#!AER-DAT1.0"
_HEADER_END = b"#End Of ASCII Header"

LAYOUT_DVS128 = 0
LAYOUT_DAVIS = 1

# (pattern on the AEChip class name, layout, width, height); first match wins.
_CHIPS: tuple[tuple[str, int, int, int], ...] = (
    (r"DAVIS640|Davis640", LAYOUT_DAVIS, 640, 480),
    (r"DAVIS346|Davis346", LAYOUT_DAVIS, 346, 260),
    (r"DAVIS240|Davis240|SBret10|DAVIS FX2", LAYOUT_DAVIS, 240, 180),
    (r"DAVIS208|Davis208", LAYOUT_DAVIS, 208, 192),
    (r"DAVIS128|Davis128", LAYOUT_DAVIS, 128, 128),
    (r"DVS128|Tmpdiff128|eDVS", LAYOUT_DVS128, 128, 128),
)

# jAER IMUSample defaults (MPU-6150), used when the header's preferences do not
# name the full-scale ranges (``ImuAccelScale`` / ``ImuGyroScale`` entries).
ACCEL_G_PER_LSB = 1.0 / 8192.0
GYRO_DPS_PER_LSB = 1.0 / 65.5
# MPU-6x50 sensitivities per full-scale range (datasheet): LSB per g and LSB per °/s.
_ACCEL_LSB_PER_G = {2: 16384.0, 4: 8192.0, 8: 4096.0, 16: 2048.0}
_GYRO_LSB_PER_DPS = {250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4}
TEMP_C_PER_LSB = 1.0 / 340.0
TEMP_OFFSET_C = 35.0


# word classes counted by the kernels
_N_EVENTS, _N_TRIG, _N_IMU, _N_APS, _N_IMU_BAD = range(5)


@numba.njit(cache=True, nogil=True)
def _unwrap(raw, state):
    """Monotonic int64 time from a raw 32-bit counter; ``state = [last_raw, offset]``."""
    if state[0] >= 0 and raw + (1 << 31) < state[0]:
        state[1] += 1 << 32
    state[0] = raw
    return raw + state[1]


@numba.njit(cache=True, nogil=True)
def _decode_dvs128(buf, addr_bytes, state, events, triggers, counts):
    """Decode big-endian (address, timestamp) records of the DVS128 layout.

    ``events`` is ``(t, x, y, p, ri)`` (``ri``: each event's record index in ``buf``), ``triggers`` ``(tt, tk)``.
    """
    t, x, y, p, ri = events
    tt, tk = triggers
    rec = addr_bytes + 4
    n = buf.shape[0] // rec
    ne = 0
    nt = 0
    for i in range(n):
        o = i * rec
        if addr_bytes == 4:
            addr = (
                (np.int64(buf[o]) << 24)
                | (np.int64(buf[o + 1]) << 16)
                | (np.int64(buf[o + 2]) << 8)
                | np.int64(buf[o + 3])
            )
        else:
            addr = (np.int64(buf[o]) << 8) | np.int64(buf[o + 1])
        o += addr_bytes
        raw = (
            (np.int64(buf[o]) << 24) | (np.int64(buf[o + 1]) << 16) | (np.int64(buf[o + 2]) << 8) | np.int64(buf[o + 3])
        )
        ts = _unwrap(raw, state)
        if addr >= 0x8000:
            tt[nt] = ts
            tk[nt] = 0
            nt += 1
            continue
        t[ne] = ts
        x[ne] = 127 - ((addr >> 1) & 0x7F)
        y[ne] = 127 - ((addr >> 8) & 0x7F)
        p[ne] = -1 if (addr & 1) else 1
        ri[ne] = i
        ne += 1
    counts[_N_EVENTS] = ne
    counts[_N_TRIG] = nt
    return n


@numba.njit(cache=True, nogil=True)
def _decode_davis(buf, sensor, state, events, triggers, imu, counts, final):
    """Decode big-endian (address, timestamp) records of the DAVIS layout.

    ``sensor`` is ``(width, height)``, ``events``, ``triggers`` as in :func:`_decode_dvs128`, ``imu``
    ``(it, imu_raw)``. Returns the number of records consumed: an IMU sample cut by the end of ``buf`` is left for
    the next call unless ``final``.
    """
    width, height = sensor
    t, x, y, p, ri = events
    tt, tk = triggers
    it, imu_raw = imu
    n = buf.shape[0] // 8
    ne = 0
    nt = 0
    ni = 0
    naps = 0
    nbad = 0
    i = 0
    while i < n:
        o = i * 8
        addr = (
            (np.int64(buf[o]) << 24) | (np.int64(buf[o + 1]) << 16) | (np.int64(buf[o + 2]) << 8) | np.int64(buf[o + 3])
        )
        raw = (
            (np.int64(buf[o + 4]) << 24)
            | (np.int64(buf[o + 5]) << 16)
            | (np.int64(buf[o + 6]) << 8)
            | np.int64(buf[o + 7])
        )
        if (addr >> 31) == 0:
            ts = _unwrap(raw, state)
            if addr & 0x400:
                tt[nt] = ts
                tk[nt] = addr & 0x7
                nt += 1
            else:
                rx = (addr >> 12) & 0x3FF
                ry = (addr >> 22) & 0x1FF
                t[ne] = ts
                # out-of-range raw addresses become 0xFFFF so validation reports them
                x[ne] = width - 1 - rx if rx < width else 0xFFFF
                y[ne] = height - 1 - ry if ry < height else 0xFFFF
                p[ne] = 1 if (addr & 0x800) else -1
                ri[ne] = i
                ne += 1
            i += 1
        elif (addr & 0xC00) == 0xC00:
            code = (addr >> 28) & 0x7
            if code != 0:
                nbad += 1
                _unwrap(raw, state)
                i += 1
                continue
            if i + 7 > n:
                if not final:
                    break
                nbad += n - i
                i = n
                break
            ok = True
            for k in range(7):
                ok2 = buf[(i + k) * 8] >> 7 == 1 and ((buf[(i + k) * 8 + 2] >> 2) & 0x3) == 0x3
                c = (buf[(i + k) * 8] >> 4) & 0x7
                if not ok2 or c != k:
                    ok = False
                    break
            if not ok:
                nbad += 1
                _unwrap(raw, state)
                i += 1
                continue
            ts = _unwrap(raw, state)
            it[ni] = ts
            for k in range(7):
                ok_ = (i + k) * 8
                w = (
                    (np.int64(buf[ok_]) << 24)
                    | (np.int64(buf[ok_ + 1]) << 16)
                    | (np.int64(buf[ok_ + 2]) << 8)
                    | np.int64(buf[ok_ + 3])
                )
                v = (w >> 12) & 0xFFFF
                if v >= 0x8000:
                    v -= 0x10000
                imu_raw[ni, k] = v
            ni += 1
            i += 7
        else:
            _unwrap(raw, state)
            naps += 1
            i += 1
    counts[_N_EVENTS] = ne
    counts[_N_TRIG] = nt
    counts[_N_IMU] = ni
    counts[_N_APS] += naps
    counts[_N_IMU_BAD] += nbad
    return i


def imu_from_raw(raw: np.ndarray, t: np.ndarray, accel_g_per_lsb: float = ACCEL_G_PER_LSB,
                 gyro_dps_per_lsb: float = GYRO_DPS_PER_LSB) -> Imu:
    """jAER ``IMUSample`` values (ax, ay, az, temp, gx, gy, gz) to an :class:`Imu` in the camera frame.

    The signs follow jAER's getters: x right, y up, z towards the scene.
    """
    raw = raw.astype(np.float32)
    accel = np.stack([-raw[:, 0], raw[:, 1], raw[:, 2]], axis=1) * np.float32(accel_g_per_lsb)
    gyro = np.stack([-raw[:, 4], raw[:, 5], -raw[:, 6]], axis=1) * np.float32(gyro_dps_per_lsb)
    temp = raw[:, 3] * np.float32(TEMP_C_PER_LSB) + np.float32(TEMP_OFFSET_C)
    return Imu(t, accel, gyro, temp)


def parse_header(data: bytes) -> tuple[list[str], int]:
    """Header lines (without ``#`` and line end) and the byte offset where records start."""
    lines: list[str] = []
    pos = 0
    while pos < len(data) and data[pos : pos + 1] == b"#":
        end = data.find(b"\n", pos)
        if end < 0:
            return lines, -1
        line = data[pos : end + 1]
        lines.append(line[1:].rstrip(b"\r\n").decode("latin-1"))
        pos = end + 1
        if line.startswith(_HEADER_END):
            break
    return lines, pos


def imu_scales_from_header(lines: list[str]) -> tuple[float, float]:
    """(g per LSB, °/s per LSB) from the jAER preferences in the header, else jAER's defaults."""
    accel, gyro = ACCEL_G_PER_LSB, GYRO_DPS_PER_LSB
    for line in lines:
        m = re.search(r'key="ImuAccelScale" value="ImuAccelScaleG(\d+)"', line)
        if m and int(m.group(1)) in _ACCEL_LSB_PER_G:
            accel = 1.0 / _ACCEL_LSB_PER_G[int(m.group(1))]
        m = re.search(r'key="ImuGyroScale" value="GyroFullScaleDegPerSec(\d+)"', line)
        if m and int(m.group(1)) in _GYRO_LSB_PER_DPS:
            gyro = 1.0 / _GYRO_LSB_PER_DPS[int(m.group(1))]
    return accel, gyro


def _header_summary(lines: list[str]) -> list[str]:
    """Header lines without the embedded jAER preferences XML."""
    out, in_prefs = [], False
    for ln in lines:
        s = ln.strip()
        if s.startswith("Start of Preferences"):
            in_prefs = True
        elif s.startswith("End of Preferences"):
            in_prefs = False
        elif not in_prefs and s and not s.startswith("<"):
            out.append(s)
    return out


def chip_from_header(lines: list[str]) -> tuple[str | None, int | None, int, int]:
    """(chip class, layout, width, height) from ``AEChip`` / ``HardwareInterface`` lines."""
    chip = None
    hw = None
    for line in lines:
        s = line.strip()
        if s.startswith("AEChip:"):
            chip = s.split(":", 1)[1].strip()
        elif s.startswith("HardwareInterface:"):
            hw = s.split(":", 1)[1].strip()
    for cand in (chip, hw):
        if not cand:
            continue
        for pat, layout, w, h in _CHIPS:
            if re.search(pat, cand):
                return chip, layout, w, h
    return chip, None, 0, 0


@register_reader
class Aedat2Reader(Reader):
    """jAER AEDAT 2.0 / 1.0: DVS128 and DAVIS (240, 346, ...) recordings with IMU samples.

    Parameters
    ----------
    path : path-like
        The recording.
    repair : bool
        Drop events that break the event model instead of raising.
    chunk_records : int
        Records (address/timestamp pairs) decoded per chunk.
    """

    format = "aedat2"
    extensions = (".aedat", ".aedat2")
    description = "jAER AEDAT 2.0/1.0 (DVS128, DAVIS240/346; events, IMU, triggers)"
    has_magic = True

    def __init__(self, path, *, repair: bool = False, chunk_records: int = MAX_CHUNK_EVENTS):
        super().__init__(path, repair=repair)
        self.chunk_records = max(7, int(chunk_records))
        with open(self.path, "rb") as f:
            head = f.read(1 << 20)
            lines, start = parse_header(head)
            while start < 0:
                more = f.read(1 << 20)
                if not more:
                    raise self.error("header never ends (no line end after the last '#' line)", offset=len(head))
                head += more
                lines, start = parse_header(head)
        if not lines or not (lines[0].startswith("!AER-DAT2.0") or lines[0].startswith("!AER-DAT1.0")):
            raise self.error("not an AEDAT 2.0/1.0 file (first line is not '#!AER-DAT2.0')", offset=0)
        self.version = 1 if lines[0].startswith("!AER-DAT1.0") else 2
        self.addr_bytes = 2 if self.version == 1 else 4
        self.record_bytes = self.addr_bytes + 4
        self.data_offset = start
        size = self.path.stat().st_size
        self.n_records = (size - start) // self.record_bytes
        self.trailing_bytes = (size - start) % self.record_bytes
        chip, layout, w, h = chip_from_header(lines)
        if layout is None:
            # An unknown chip: decide the layout from the addresses, size from the largest address seen.
            layout = LAYOUT_DVS128 if self.addr_bytes == 2 else self._guess_layout()
            w, h = (128, 128) if layout == LAYOUT_DVS128 else self._scan_davis_size()
        if layout == LAYOUT_DAVIS and self.addr_bytes == 2:
            raise self.error("AEDAT 1.0 (16-bit addresses) cannot hold DAVIS addresses", offset=0)
        self.layout = layout
        self.accel_g_per_lsb, self.gyro_dps_per_lsb = imu_scales_from_header(lines)
        streams = ["events", "triggers"] + (["imu"] if layout == LAYOUT_DAVIS else [])
        meta = {
            "aedat_version": f"{self.version}.0",
            "chip": chip or "",
            "layout": "DVS128" if layout == LAYOUT_DVS128 else "DAVIS",
            "header": "\n".join(_header_summary(lines))[:4000],
            "coordinates": "x mirrored as jAER shows it; y counted from the top (jAER counts from the bottom)",
        }
        if layout == LAYOUT_DAVIS:
            meta["imu_accel_g_per_lsb"] = self.accel_g_per_lsb
            meta["imu_gyro_dps_per_lsb"] = self.gyro_dps_per_lsb
        self.info = StreamInfo(str(self.path), self.format, w, h, streams, meta)
        self._counts = np.zeros(5, np.int64)

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        return head.startswith(MAGIC_2) or head.startswith(MAGIC_1)

    # first-pass helpers for files whose chip class is unknown ----------------------
    def _records(self, count: int) -> np.ndarray:
        with open(self.path, "rb") as f:
            f.seek(self.data_offset)
            return np.frombuffer(f.read(min(count, self.n_records) * self.record_bytes), dtype=">u4").reshape(-1, 2)

    def _guess_layout(self) -> int:
        rec = self._records(1 << 16)
        return LAYOUT_DAVIS if len(rec) and int(rec[:, 0].max()) > 0xFFFF else LAYOUT_DVS128

    def _scan_davis_size(self) -> tuple[int, int]:
        mx = my = 0
        with open(self.path, "rb") as f:
            f.seek(self.data_offset)
            while True:
                b = f.read(self.chunk_records * 8)
                if len(b) < 8:
                    break
                a = np.frombuffer(b[: len(b) // 8 * 8], dtype=">u4")[0::2]
                dvs = a[(a >> 31) == 0]
                dvs = dvs[(dvs & 0x400) == 0]
                if len(dvs):
                    mx = max(mx, int(((dvs >> 12) & 0x3FF).max()))
                    my = max(my, int(((dvs >> 22) & 0x1FF).max()))
        return mx + 1, my + 1

    # streaming ----------------------------------------------------------------------
    def _raise_at(self, chunk: RecordingChunk, reason: str, index: int):
        # events are interleaved with IMU/APS/trigger records: point at the event's own record
        rec = chunk.extra.get("records")
        if rec is None:
            super()._raise_at(chunk, reason, index)
        ev = chunk.events
        offset = int(chunk.extra["byte_offset"]) + int(rec[index]) * self.record_bytes
        raise self.error(f"{reason} (t={int(ev.t[index])} us, x={int(ev.x[index])}, y={int(ev.y[index])}, "
                         f"sensor {ev.width}x{ev.height}); use --repair to drop such events", offset=offset)

    # seeking: a token is the record of an event, with the 32-bit wraps before it in the bits above --------
    def resume_at(self, token: int) -> None:
        self._start_record, self._start_wraps = record_token(self, token, self.n_records)

    def _chunks(self) -> Iterator[RecordingChunk]:
        w, h = self.width, self.height
        state = np.array([-1, 0], np.int64)
        start = getattr(self, "_start_record", 0)
        if start:
            state[1] = np.int64(self._start_wraps) << 32  # the first record after the point is not compared
        counts = self._counts
        counts[:] = 0
        cap = self.chunk_records
        rb = self.record_bytes
        t_before = None
        with open(self.path, "rb") as f:
            f.seek(self.data_offset + start * rb)
            offset = self.data_offset + start * rb
            pending = b""
            while True:
                data = f.read(cap * rb - len(pending))
                buf_bytes = pending + data
                final = len(data) == 0 or f.tell() >= self.data_offset + self.n_records * rb
                usable = len(buf_bytes) // rb * rb
                if usable == 0:
                    break
                buf = np.frombuffer(buf_bytes, np.uint8, usable)
                n = usable // rb
                t = np.empty(n, np.int64)
                x = np.empty(n, np.uint16)
                y = np.empty(n, np.uint16)
                p = np.empty(n, np.int8)
                tt = np.empty(n, np.int64)
                tk = np.empty(n, np.int16)
                ri = np.empty(n, np.int32)
                if self.layout == LAYOUT_DVS128:
                    used = _decode_dvs128(buf, self.addr_bytes, state, (t, x, y, p, ri), (tt, tk), counts)
                    ni = 0
                    it = imu_raw = None
                else:
                    it = np.empty(n // 7 + 1, np.int64)
                    imu_raw = np.empty((n // 7 + 1, 7), np.int32)
                    used = _decode_davis(buf, (w, h), state, (t, x, y, p, ri), (tt, tk), (it, imu_raw), counts, final)
                    ni = int(counts[_N_IMU])
                ne, nt = int(counts[_N_EVENTS]), int(counts[_N_TRIG])
                # an event record starts nothing else (IMU samples are whole): decoding can begin there
                pts_t, pts_k = row_points(t[:ne], t_before)
                record0 = (offset - self.data_offset) // rb
                tokens = (ri[pts_k].astype(np.int64) + record0) | ((pts_t >> 32) << RECORD_TOKEN_BITS)
                if ne:
                    t_before = int(t[ne - 1])
                chunk = RecordingChunk(
                    Events(t[:ne], x[:ne], y[:ne], p[:ne], w, h),
                    imu=imu_from_raw(imu_raw[:ni], it[:ni], self.accel_g_per_lsb, self.gyro_dps_per_lsb)
                    if ni
                    else None,
                    triggers=Triggers(tt[:nt], tk[:nt]) if nt else None,
                    extra={"byte_offset": offset, "records": ri[:ne], "resume_points": (pts_t, tokens)},
                )
                yield chunk
                offset += used * rb
                pending = buf_bytes[used * rb : usable]
                if final and not pending:
                    break
                if final and pending:
                    # only an incomplete IMU sample can remain; the last call consumes it
                    continue
        self.info.metadata["aps_words_skipped"] = int(counts[_N_APS])
        self.info.metadata["imu_words_bad"] = int(counts[_N_IMU_BAD])
        if self.trailing_bytes:
            if not self.repair:
                raise self.error(
                    f"file ends inside a record ({self.trailing_bytes} of {rb} bytes); truncated file",
                    offset=self.data_offset + self.n_records * rb,
                )
            self.repaired["truncated record"] = self.repaired.get("truncated record", 0) + 1
