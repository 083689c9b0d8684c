"""Streaming reader of AEDAT 4.0 files (iniVation DV, dv-processing).

File layout: the magic ``#!AER-DAT4.0\\r\\n``, an int32 header length, the
IOHeader flatbuffer (compression, position of the file data table, infoNode XML
describing the streams), then packets in recording order — each an int32
stream id, an int32 payload length and the payload (one compressed
size-prefixed flatbuffer) — and, when the recorder closed the file properly,
the file data table (an index of all packets) at the end.

The reader streams packet by packet in file order and never needs the data
table; it reads the table only to report event count and duration up front
when the table is small and has those fields.
"""

from __future__ import annotations

import io
import os
import struct
from typing import Iterator

import numpy as np

from ...aedat4_plain import chosen_streams, stream_metadata, totals_by_stream
from ...errors import ConfigError
from ...events import RecordingChunk
from ..base import MAX_CHUNK_EVENTS, Reader, StreamInfo, register_reader
from . import _lz4frame
from ._codec import COMPRESSION_NAMES, CodecError, Decompressor
from ._flatbuffers import FlatbufferError
from ._pending import PendingChunk
from ._prefetch import ordered_map, prefetch
from ._schema import (
    data_table_rows,
    data_table_totals,
    decode_frame,
    decode_imu,
    decode_triggers,
    lz4_data_table_totals,
)
from .fastpath import EventPaths, HeaderPaths
from .fastpath._header_scan import MAGIC
from .fastpath._info import KNOWN_TYPES, StreamDecl

_PACKET_HEADER = struct.Struct("<ii")
#: the data table is read up front only when at most this large
_MAX_TABLE = 16 << 20
#: data sections at least this long are read and decompressed ahead in a worker thread
_PREFETCH_MIN_BYTES = 4 << 20
#: decompressed bytes handed over per batch (a few batches are in flight)
_PREFETCH_BATCH_BYTES = 1 << 20
#: at most this many threads decompress packets (when the machine has that many spare cores)
_MAX_DECODE_THREADS = 4


#: events per chunk at most. What the reader holds is a few chunks' columns (those the consumer still uses and the
#: pooled sets, 13 bytes an event each), so it is this bound, reached only by a recording longer than a few chunks:
#: at ``MAX_CHUNK_EVENTS`` (1 Mi) the 0.75 M-event conveyor demo stayed below it and the demo played 10× peaked
#: 1.15× higher in ``evsort filter`` (179 → 204 MiB); at 256 Ki both reach it (177 → 180 MiB), for the same CPU time
CHUNK_EVENTS = MAX_CHUNK_EVENTS // 4
#: events per chunk after :meth:`Aedat4Reader.resume_at`
RESUMED_CHUNK_EVENTS = 1 << 16


@register_reader
class Aedat4Reader(HeaderPaths, EventPaths, Reader):
    """Read AEDAT 4.0: events, frames, IMU samples and triggers of one camera.

    The first stream of each type (EVTS, FRME, IMUS, TRIG) is read; further
    streams of a known type (a second camera) and streams of other types
    (poses, bounding boxes, ...) are skipped and listed in ``info.metadata``.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.aedat4`` file.
    repair : bool
        Drop events that break the event model instead of raising.
    streams : iterable of str, optional
        Read only these of ``"events"``, ``"frames"``, ``"imu"``, ``"triggers"``
        (default all); the others' packets are skipped undecoded.
    """

    format = "aedat4"
    extensions = (".aedat4",)
    description = "AEDAT 4.0 (iniVation DV / dv-processing): events, frames, IMU, triggers"
    has_magic = True

    def __init__(self, path, *, repair: bool = False, streams=None):
        super().__init__(path, repair=repair)
        wanted = set(KNOWN_TYPES.values()) if streams is None else set(streams)
        unknown = wanted - set(KNOWN_TYPES.values())
        if unknown:
            raise ConfigError(f"unknown AEDAT4 stream names {sorted(unknown)}; use {sorted(KNOWN_TYPES.values())}")
        self._wanted = wanted
        self._size = self.file_stat.st_size
        # unbuffered: the header and the table are one read each; the first stream takes the
        # handle over, so reading a file opens it once (a second open was ~2 % of a small read)
        self._file = None
        try:
            f = self._file = open(self.path, "rb", buffering=0)
            self._read_header(f)
            table = self._read_table(f)
        except OSError as e:
            self.close()
            raise self.error(f"cannot read: {e.strerror or e}") from None
        except BaseException:
            self.close()
            raise
        self._table_totals = table
        self.info = self._stream_info(table)

    def close(self) -> None:
        """Release the file when no stream took it over (a stream closes its own when it ends)."""
        f, self._file = getattr(self, "_file", None), None
        if f is not None:
            f.close()

    def __del__(self):
        self.close()

    # header ------------------------------------------------------------------------
    @classmethod
    def sniff(cls, head: bytes, path) -> bool:
        return head.startswith(MAGIC)

    def _take_header(self, code: int, table_pos: int, streams: list[StreamDecl], data_start: int) -> None:
        at = len(MAGIC) + 4  # where the IOHeader starts: errors about its content point there
        if code not in COMPRESSION_NAMES:
            raise self.error(f"unknown compression code {code} in the header", offset=at)
        self._compression = code
        self._decompress = Decompressor(code)
        self._data_start = data_start
        self._table_position = table_pos
        # packets end where the data table begins; without a table, at the end of the file
        has_table = self._data_start <= table_pos <= self._size
        self._data_end = table_pos if has_table else self._size
        self._has_table = has_table and table_pos < self._size
        self._streams = streams
        self._by_id = {s.id: s for s in streams}
        self._chosen = chosen = chosen_streams(streams)
        size_from = chosen.get("EVTS") or chosen.get("FRME")
        if size_from is None:
            raise self.error("header declares neither an event nor a frame stream", offset=at)
        if not size_from.width or not size_from.height or size_from.width < 0 or size_from.height < 0:
            raise self.error(f"stream {size_from.id} ({size_from.type}) declares no valid sizeX/sizeY", offset=at)
        self._width, self._height = size_from.width, size_from.height

    def _read_table(self, f) -> dict | None:
        """Per-stream totals from the file data table, or None when absent, big or unreadable."""
        self._table_note = "absent"
        self._table_error: str | None = None
        if not self._has_table:
            if self._table_position > self._size:
                self._table_note = (
                    f"missing: header places it at byte {self._table_position} beyond the end of the file"
                )
            return None
        n = self._size - self._table_position
        if n > _MAX_TABLE:
            self._table_note = f"present ({n} bytes), not read up front"
            return None
        f.seek(self._table_position)
        raw = f.read(n)
        ids = np.array(sorted(self._by_id), np.int64)
        first, last = self._data_start + 8, self._data_end
        totals = None
        if self._compression in (1, 2) and _lz4frame.available():
            totals = lz4_data_table_totals(raw, ids, first, last)
        try:
            if totals is None:
                totals = data_table_totals(self._decompress(raw), ids, first, last)
            ok, packets, elements, t0, t1, has_el, has_t = totals
        except (CodecError, FlatbufferError) as e:
            # streaming does not need the table; the error is raised after the last packet
            self._table_note = f"unreadable ({e})"
            self._table_error = str(e)
            return None
        # the table must describe this file's packets, else its counts are not trusted
        if not ok:
            self._table_note = "inconsistent with the packets (ignored)"
            return None
        self._table_note = "present"
        return totals_by_stream(ids, packets, elements, t0, t1, has_el, has_t)

    def _stream_info(self, totals: dict | None) -> StreamInfo:
        chosen = self._chosen
        streams = [KNOWN_TYPES[k] for k in ("EVTS", "FRME", "IMUS", "TRIG") if k in chosen]
        meta, count, duration = stream_metadata(
            self._streams, chosen, self._compression, self._table_note, totals
        )
        return StreamInfo(
            path=str(self.path),
            format=self.format,
            width=self._width,
            height=self._height,
            streams=streams,
            metadata=meta,
            event_count=count,
            duration_us=duration,
        )

    # seeking -----------------------------------------------------------------------
    def packet_index(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Event packets' start times and header offsets from the file data table (None: no usable table)."""
        ev = self._chosen.get("EVTS")
        if ev is None or not self._has_table:
            return None
        try:
            with open(self.path, "rb") as f:
                f.seek(self._table_position)
                raw = f.read(self._size - self._table_position)
            rows = data_table_rows(self._decompress(raw))
        except (OSError, CodecError, FlatbufferError):
            return None  # streaming reports a broken table; seeking just goes without it
        rows = rows[(rows[:, 1] == ev.id) & (rows[:, 2] != np.iinfo(np.int64).min)]
        token = rows[:, 0] - 8  # the table points at the payload, past the 8-byte packet header
        t = rows[:, 2]
        ok = (token >= self._data_start) & (token < self._data_end)
        if not ok.all() or np.any(np.diff(t[ok]) < 0):
            return None  # not this file's packets in order: do not trust it
        return t, token

    def resume_points(self, chunk: RecordingChunk) -> tuple[np.ndarray, np.ndarray] | None:
        offsets = chunk.extra.get("packet_offsets")
        starts = chunk.extra.get("packet_starts")
        ev = chunk.events
        if offsets is None or starts is None or not len(offsets) or not len(ev):
            return None
        # a packet begun in the previous chunk is listed with start 0: its recorded time is this
        # chunk's first, later than its true start, which keeps "all events from t on come after it" true
        keep = starts < len(ev)
        return ev.t[starts[keep]].astype(np.int64), offsets[keep].astype(np.int64)

    def resume_at(self, token: int) -> None:
        token = int(token)
        if not self._data_start <= token < self._data_end:
            raise self.error(f"seek point {token} lies outside the packets", offset=token)
        self._data_start = token
        # a seek wants its first events soon: in a sparse stream a full chunk would span minutes
        self._chunk_cap = RESUMED_CHUNK_EVENTS

    # streaming ---------------------------------------------------------------------
    def _open_at_packets(self):
        """The file, placed at its first packet: the handle the header was read with, when no stream took it yet."""
        raw, self._file = self._file, None
        try:
            f = open(self.path, "rb") if raw is None else io.BufferedReader(raw)
            f.seek(self._data_start)
        except OSError as e:
            raise self.error(f"cannot open: {e.strerror or e}") from None
        return f

    def _raw_packets(self) -> Iterator[tuple[int, int, str, bytes]]:
        """``(file offset, stream id, type, compressed payload)`` of the streams read, in file order."""
        # packets of streams not read are skipped without decompressing them
        chosen = {s.id: s.type for s in self._chosen.values() if KNOWN_TYPES[s.type] in self._wanted}
        with self._open_at_packets() as f:
            pos, end = self._data_start, self._data_end
            unpack = _PACKET_HEADER.unpack
            head = f.read(min(8, end - pos))
            while pos < end:
                if len(head) < 8:
                    raise self.error(
                        f"file ends inside a packet header ({len(head)} of 8 bytes; truncated)", offset=pos
                    )
                sid, size = unpack(head)
                nxt = pos + 8 + size
                if size < 0 or nxt > end:
                    raise self._bad_header(pos, sid, size)
                more = min(8, end - nxt)  # the next packet's header comes with this payload: one read per packet
                kind = chosen.get(sid)
                if kind is None:
                    if sid not in self._by_id:
                        raise self._bad_header(pos, sid, size)
                    f.seek(size, os.SEEK_CUR)
                    head = f.read(more)
                else:
                    data = f.read(size + more)
                    if len(data) < size:
                        raise self.error(
                            f"file ends inside a packet ({len(data)} of {size} bytes; truncated)", offset=pos
                        )
                    view = memoryview(data)
                    head = view[size:]
                    yield pos, sid, kind, view[:size]
                pos = nxt
        self._check_after_packets()

    def _check_after_packets(self) -> None:
        """Errors found in what follows the last packet (the data table), raised once the packets are read."""
        if self._table_error is not None:
            raise self.error(
                f"the file data table is unreadable ({self._table_error}): truncated or corrupt after its last packet",
                offset=self._table_position,
            )
        if self._table_position > self._size and self._data_end == self._size:
            raise self.error(
                f"file ends at byte {self._size}, before the data table the header places at byte "
                f"{self._table_position} (truncated)",
                offset=self._size,
            )

    def _bad_header(self, pos: int, sid: int, size: int):
        """The error for a packet header that does not fit the file."""
        end = self._data_end
        if sid not in self._by_id and 0 <= size and pos + 8 + size <= end:
            return self.error(f"packet of stream id {sid}, which the header does not declare (corrupt)", offset=pos)
        if size >= 0 and end == self._size:
            return self.error(
                f"packet of {size} bytes runs past the end of the file at byte {end} (truncated)", offset=pos
            )
        return self.error(
            f"packet length {size} does not fit the data section ending at byte {end} (corrupt)", offset=pos
        )

    def _inflate(self, item: tuple[int, int, str, bytes]) -> tuple[int, int, str, bytes]:
        pos, sid, kind, payload = item
        try:
            return pos, sid, kind, self._decompress(payload)
        except CodecError as e:
            raise self.error(f"{kind} packet of stream {sid}: {e}", offset=pos) from None

    def _packets(self, raw: Iterator[tuple[int, int, str, bytes]]) -> Iterator[tuple[int, int, str, bytes]]:
        """``(file offset, stream id, type, decompressed payload)`` of the packets ``raw`` (:meth:`_raw_packets`).

        Long files are read one batch ahead in a worker thread; with spare cores
        the decompression is spread over a few more threads.
        """
        data_bytes = self._data_end - self._data_start
        if data_bytes < _PREFETCH_MIN_BYTES:
            return map(self._inflate, raw)
        workers = min(_MAX_DECODE_THREADS, (os.cpu_count() or 1) - 1)
        if workers >= 2:
            inflated = ordered_map(self._inflate, raw, lambda item: len(item[3]), workers=workers)
        else:
            inflated = map(self._inflate, raw)
        # a fixed batch size (not one scaled to the file) keeps memory independent of the length
        return prefetch(inflated, lambda item: len(item[3]), batch_bytes=_PREFETCH_BATCH_BYTES)

    def _chunks(self) -> Iterator[RecordingChunk]:
        ev_decl = self._chosen.get("EVTS")
        ev_total = (self._table_totals or {}).get(ev_decl.id, {}).get("elements") if ev_decl is not None else 0
        cap = getattr(self, "_chunk_cap", CHUNK_EVENTS)
        pending = PendingChunk(self._width, self._height, self._chosen.get("FRME"), ev_total, cap)
        body = self._event_body(pending)  # the fast path or the checked one (.fastpath)
        try:
            yield from body
        except Exception:
            # hand on what was decoded before the bad spot, then report it
            if pending.has_data():
                yield pending.take()
            raise
        finally:
            body.close()
        if pending.has_data():
            yield pending.take()

    def _side_packet(self, pending: PendingChunk, kind: str, sid: int, buf, pos: int) -> list[RecordingChunk]:
        """Add a frame, IMU or trigger packet; returns the chunks that became full."""
        try:
            if kind == "FRME":
                return pending.add_frame(decode_frame(buf), pos)
            if kind == "IMUS":
                return pending.add_side(pending.imu, decode_imu(buf), pos)
            return pending.add_side(pending.triggers, decode_triggers(buf), pos)
        except FlatbufferError as e:
            raise self._packet_error(kind, sid, e, pos) from None

    def _packet_error(self, kind: str, sid: int, e: FlatbufferError, pos: int):
        return self.error(
            f"{kind} packet of stream {sid}: {e.reason} (byte {e.position} of the decompressed packet)", offset=pos
        )

    def _raise_at(self, chunk: RecordingChunk, reason: str, index: int):
        offsets = chunk.extra.get("packet_offsets")
        starts = chunk.extra.get("packet_starts")
        if offsets is None or not len(offsets):
            return super()._raise_at(chunk, reason, index)
        j = int(np.searchsorted(starts, index, side="right")) - 1
        ev = chunk.events
        detail = (
            f"event {index - int(starts[j])} of the event packet: {reason} (t={int(ev.t[index])} us, "
            f"x={int(ev.x[index])}, y={int(ev.y[index])}, sensor {ev.width}x{ev.height}); use --repair to drop such "
            "events"
        )
        raise self.error(detail, offset=int(offsets[j]))
