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
import mmap
import os
import struct
from collections import deque
from typing import Iterator

import numpy as np

from ...errors import ConfigError
from ...events import RecordingChunk
from ..base import MAX_CHUNK_EVENTS, Reader, StreamInfo, register_reader
from . import _info_scan as scan
from . import _lz4frame
from ._codec import COMPRESSION_NAMES, CodecError, Decompressor
from ._event_runs import (
    ENTRY_FIELDS,
    INFLATE_BAD_HEADER,
    INFLATE_BLOCK_END,
    INFLATE_DATA_END,
    INFLATE_NO_ROOM,
    INFLATE_SLAB_FULL,
    KIND_EVENTS,
    KIND_SIDE,
    KIND_SKIP,
    KIND_UNDECLARED,
    UNPACK_BAD_PACKET,
    UNPACK_FULL,
    UNPACK_SIDE,
    inflate_packets,
    unpack_packets,
)
from ._flatbuffers import FlatbufferError, root_error
from ._header_scan import MAGIC, MORE_BYTES, scan_header
from ._info import KNOWN_TYPES, StreamDecl, parse_info, scanned_rows, streams_from_rows
from ._lz4frame import FRAME_ERROR, FRAME_TRAILING, FrameDecoder
from ._pending import PendingChunk
from ._prefetch import ordered_map, prefetch
from ._schema import (
    data_table_rows,
    data_table_totals,
    decode_frame,
    decode_header,
    decode_imu,
    decode_triggers,
    lz4_data_table_totals,
)

_PACKET_HEADER = struct.Struct("<ii")
#: headers longer than this are corrupt, not real (DV's are a few KiB)
_MAX_HEADER = 64 << 20
#: bytes read at first for the header (DV's are ~3 KiB; a longer one is read on)
_HEAD_BYTES = 8 << 10
#: the data table is read up front only when at most this large
_MAX_TABLE = 16 << 20
#: data sections at least this long are read and decompressed ahead in a worker thread
_PREFETCH_MIN_BYTES = 4 << 20
#: decompressed bytes handed over per batch (a few batches are in flight)
_PREFETCH_BATCH_BYTES = 1 << 20
#: at most this many threads decompress packets (when the machine has that many spare cores)
_MAX_DECODE_THREADS = 4
#: file bytes read at a time when event packets are decoded in runs (a longer packet grows it)
_RUN_BLOCK_BYTES = 4 << 20
_MAP_POPULATE = getattr(mmap, "MAP_POPULATE", 0)  # map the window's pages in one go (Linux)
#: decompressed packets per slab: bytes (a longer packet grows it) and entries
_RUN_SLAB_BYTES = 1 << 20
_RUN_SLAB_ENTRIES = 2048
#: packet records (offset, first event) an unpack call returns at most
_RUN_RECORDS = 4096
#: stream ids index a table in the run kernel; files with larger ids are read packet by packet
_MAX_RUN_STREAM_ID = 1 << 16


#: slabs handed back by finished reads, for the next read (fresh pages cost a fault each);
#: a deque's append and pop are atomic, so threads may share it
_SPARE_SLABS: deque = deque(maxlen=4)


class _Slab:
    """Decompressed packets (``data``) and their ``entries`` (see :data:`ENTRY_FIELDS`)."""

    __slots__ = ("data", "entries", "used", "n")

    def __init__(self, nbytes: int, n_entries: int):
        self.data = np.empty(nbytes, np.uint8)
        self.entries = np.empty((n_entries, ENTRY_FIELDS), np.int64)
        self.used = self.n = 0


def _map_window(fileno: int, length: int, offset: int) -> mmap.mmap:
    """A read-only map of file bytes ``[offset, offset + length)``; its pages loaded at once where the OS can."""
    if _MAP_POPULATE:
        return mmap.mmap(fileno, length, offset=offset, flags=mmap.MAP_SHARED | _MAP_POPULATE, prot=mmap.PROT_READ)
    return mmap.mmap(fileno, length, offset=offset, access=mmap.ACCESS_READ)


def _i32_at(block: np.ndarray, i: int) -> int:
    return int(block[i : i + 4].view("<i4")[0])


def _frame_reason(outcome: int, result: int) -> str:
    if outcome == FRAME_ERROR:
        return FrameDecoder.reason(result % (1 << 64))
    if outcome == FRAME_TRAILING:
        return f"{result} bytes follow the LZ4 frame"
    return "frame is truncated"


#: events per chunk after :meth:`Aedat4Reader.resume_at`
RESUMED_CHUNK_EVENTS = 1 << 16


@register_reader
class Aedat4Reader(Reader):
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

    def _read_header(self, f) -> None:
        """The header's fields and streams: in one compiled pass when it is clean, else checked step by step."""
        head = self.sniffed_head
        if head is None:
            head = f.read(_HEAD_BYTES)
        fields = np.empty(5, np.int64)
        rows = np.empty((scan.MAX_STREAMS, scan.COLUMNS), np.int64)
        n = scan_header(np.frombuffer(head, np.uint8), _MAX_HEADER, fields, rows)
        if n == MORE_BYTES and len(head) == _HEAD_BYTES:  # a long header: read the rest of it
            head += f.read(len(MAGIC) + 4 + int(fields[0]) - len(head))
            n = scan_header(np.frombuffer(head, np.uint8), _MAX_HEADER, fields, rows)
        if n < 0:
            f.seek(0)
            return self._read_header_checked(f)
        length, code, table_pos, a, b = fields.tolist()
        try:
            streams = streams_from_rows(scanned_rows(head[a:b].decode("ascii"), rows, n))
        except ValueError as e:
            raise self.error(f"header: {e}", offset=len(MAGIC) + 4) from None
        self._take_header(code, table_pos, streams, len(MAGIC) + 4 + length)

    def _read_header_checked(self, f) -> None:
        head = f.read(len(MAGIC) + 4)
        if not head:
            raise self.error("file is empty", offset=0)
        if not head.startswith(MAGIC[: len(head)]) or len(head) < len(MAGIC):
            if head.startswith(MAGIC[: len(head)]):
                raise self.error("file ends inside the AEDAT4 magic", offset=len(head))
            raise self.error(f"not an AEDAT 4.0 file: starts with {head[:14]!r}, expected {MAGIC!r}", offset=0)
        if len(head) < len(MAGIC) + 4:
            raise self.error("file ends before the header length", offset=len(head))
        (n,) = struct.unpack_from("<i", head, len(MAGIC))
        if n < 8 or n > _MAX_HEADER:
            raise self.error(f"header length {n} is implausible (corrupt header)", offset=len(MAGIC))
        body = f.read(n)
        if len(body) < n:
            raise self.error(f"file ends inside the {n}-byte header (truncated)", offset=len(head) + len(body))
        try:
            code, table_pos, xml = decode_header(body)
        except FlatbufferError as e:
            raise self.error(f"corrupt IOHeader: {e.reason}", offset=len(head) + e.position) from None
        try:
            streams = parse_info(xml)
        except ValueError as e:
            raise self.error(f"header: {e}", offset=len(head)) from None
        self._take_header(code, table_pos, streams, len(head) + n)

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
        chosen: dict[str, StreamDecl] = {}
        for s in sorted(streams, key=lambda s: s.id):
            if s.type in KNOWN_TYPES and s.type not in chosen:
                chosen[s.type] = s
        self._chosen = chosen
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
        totals: dict[int, dict] = {}
        for j, sid in enumerate(ids.tolist()):
            if not packets[j]:
                continue
            entry: dict = {"packets": int(packets[j])}
            if has_el[j]:
                entry["elements"] = int(elements[j])
            if has_t[j]:
                entry["t_start"] = int(t0[j])
                entry["t_end"] = int(t1[j])
            totals[sid] = entry
        return totals

    def _stream_info(self, totals: dict | None) -> StreamInfo:
        chosen = self._chosen
        streams = [KNOWN_TYPES[k] for k in ("EVTS", "FRME", "IMUS", "TRIG") if k in chosen]
        first = chosen.get("EVTS") or chosen.get("FRME")
        described = [s.as_dict() for s in self._streams]
        meta: dict = {
            "camera": first.source,
            "compression": COMPRESSION_NAMES[self._compression],
            "streams": described,
            "data_table": self._table_note,
        }
        if first.ts_offset is not None:
            meta["ts_offset_us"] = first.ts_offset
        skipped = [dict(d) for s, d in zip(self._streams, described) if chosen.get(s.type) is not s]
        if skipped:
            meta["skipped_streams"] = skipped
        count = duration = None
        if totals is not None:
            counts = {}
            for kind, s in chosen.items():
                tot = totals.get(s.id, {"elements": 0})
                if "elements" in tot:
                    counts[KNOWN_TYPES[kind]] = tot["elements"]
            if counts:
                meta["counts"] = counts
            ev = chosen.get("EVTS")
            if ev is not None:
                tot = totals.get(ev.id, {"elements": 0})
                count = tot.get("elements")
                if "t_start" in tot:
                    duration = tot["t_end"] - tot["t_start"]
                elif count == 0:
                    duration = 0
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
        cap = getattr(self, "_chunk_cap", MAX_CHUNK_EVENTS)
        pending = PendingChunk(self._width, self._height, self._chosen.get("FRME"), ev_total, cap)
        body = self._chunks_by_runs(pending) if self._runs_possible() else self._chunks_by_packet(pending)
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

    def _chunks_by_packet(self, pending: PendingChunk) -> Iterator[RecordingChunk]:
        """One packet at a time through Python (Zstandard files, or no direct liblz4)."""
        raw = self._raw_packets()
        packets = self._packets(raw)
        try:
            for pos, sid, kind, buf in packets:
                if kind == "EVTS":
                    try:
                        full, k, n = pending.add_event_packet(buf, pos)
                        while full is not None:
                            yield full
                            full, k, n = pending.add_event_packet(buf, pos, k)
                    except FlatbufferError as e:
                        raise self._packet_error(kind, sid, e, pos) from None
                else:
                    yield from self._side_packet(pending, kind, sid, buf, pos)
        finally:
            close = getattr(packets, "close", None)
            if close is not None:
                close()
            raw.close()  # the file now, not when a garbage collection reaches the generator

    # event packets in runs ------------------------------------------------------------
    def _runs_possible(self) -> bool:
        """Whether :meth:`_chunks_by_runs` can read this file (LZ4 or raw packets, small stream ids)."""
        if self._compression not in (0, 1, 2) or (self._compression and not _lz4frame.available()):
            return False
        return min(self._by_id) >= 0 and max(self._by_id) < _MAX_RUN_STREAM_ID

    def _chunks_by_runs(self, pending: PendingChunk) -> Iterator[RecordingChunk]:
        """Event packets decoded in runs (:mod:`._event_runs`); other packets in Python."""
        kinds = np.full(max(self._by_id) + 1, KIND_UNDECLARED, np.int8)
        kinds[list(self._by_id)] = KIND_SKIP
        names = {}
        for s in self._chosen.values():
            if KNOWN_TYPES[s.type] in self._wanted:
                kinds[s.id] = KIND_EVENTS if s.type == "EVTS" else KIND_SIDE
                names[s.id] = s.type
        # one thread: on two cores a decompressing worker thread cost more CPU than it
        # saved (GIL hand-overs between the two Python loops), and the consumer of the
        # chunks has the other core; slabs handed back are filled again (no fresh pages)
        free = _SPARE_SLABS
        slabs = self._slabs(kinds, free)
        rec_at = np.empty(_RUN_RECORDS, np.int64)
        rec_k = np.empty(_RUN_RECORDS, np.int64)
        width, height = self._width, self._height
        done = 0
        try:
            for slab in slabs:
                data, entries, i, n = slab.data, slab.entries, 0, slab.n
                while i < n:
                    full = pending.columns()
                    if full is not None:
                        yield full
                        continue
                    outcome, i, k, last, bad, nrec, done, d1, d2 = unpack_packets(
                        data, entries, i, n, kinds, done, pending.t, pending.x, pending.y, pending.p, pending.k,
                        width, height, pending.last_t, rec_at, rec_k)
                    pending.absorb_run(k, last, bad, rec_at[:nrec], rec_k[:nrec])
                    if outcome == UNPACK_FULL:
                        full = pending.take()
                        pending.next_need = d1 - done  # size the next chunk for the rest of this packet
                        yield full
                    elif outcome == UNPACK_SIDE:
                        at, sid, start, size = (int(v) for v in entries[i])
                        payload = data[start : start + size]
                        buf = (
                            self._inflate((at, sid, names[sid], payload))[3] if self._compression else payload.tobytes()
                        )
                        yield from self._side_packet(pending, names[sid], sid, buf, at)
                        i += 1
                    elif outcome == UNPACK_BAD_PACKET:
                        at, sid, start, size = (int(v) for v in entries[i])
                        raise self._packet_error(
                            "EVTS", sid, root_error(data[start : start + size], b"EVTS", d1, d2), at
                        )
                    # UNPACK_RECORDS_FULL: the records are taken; go on
                free.append(slab)
        finally:
            close = getattr(slabs, "close", None)
            if close is not None:
                close()

    def _slabs(self, kinds: np.ndarray, free: deque) -> Iterator["_Slab"]:
        """Slabs of decompressed packets in file order (:func:`inflate_packets`), reusing those in ``free``."""
        compressed = self._compression != 0
        if compressed:
            dec = _lz4frame.thread_decoder()
            fn, sizes, opts = dec.fn, dec.sizes, dec.opts
        else:
            dec, fn, sizes, opts = None, 0, np.zeros(2, np.uint64), np.zeros(4, np.uint32)
        block = np.empty(0, np.uint8)
        self._map_failed = False
        end = self._data_end

        def fresh() -> _Slab:
            while free:
                try:
                    slab = free.popleft()
                except IndexError:  # another thread took the last one
                    break
                if slab.data.shape[0] == _RUN_SLAB_BYTES and slab.entries.shape[0] == _RUN_SLAB_ENTRIES:
                    return slab  # (a slab grown for a long packet is let go)
            return _Slab(_RUN_SLAB_BYTES, _RUN_SLAB_ENTRIES)

        with self._open_at_packets() as f:
            block_at, pos, valid = self._data_start, 0, 0
            if block_at < end:  # the first window before the first kernel call (one call fewer)
                block, block_at, pos, valid = self._next_block(f, block, block_at, pos, valid)
            slab = fresh()
            slab.used = slab.n = 0
            while True:
                outcome, pos, slab.used, slab.n, d1, d2 = inflate_packets(
                    block, pos, valid, block_at, end, kinds, compressed, fn, dec.ctx if dec else 0, sizes, opts,
                    slab.data, slab.used, slab.entries, slab.n)
                at = block_at + pos
                if outcome == INFLATE_DATA_END:
                    if slab.n:
                        yield slab
                    break
                if outcome == INFLATE_BLOCK_END:
                    try:
                        block, block_at, pos, valid = self._next_block(f, block, block_at, pos, valid)
                    except Exception:
                        if slab.n:
                            yield slab  # what came before the bad spot goes first
                        raise
                elif outcome == INFLATE_SLAB_FULL:
                    if d1 == -1:
                        dec.renew()  # the frame that did not fit was left half decoded
                    yield slab
                    slab = fresh()
                    slab.used = slab.n = 0
                elif outcome == INFLATE_NO_ROOM:
                    if compressed:
                        dec.renew()
                    slab.data = np.empty(max(d1, 2 * slab.data.shape[0]), np.uint8)
                else:
                    if outcome != INFLATE_BAD_HEADER:
                        # before the slab goes out: the consumer decodes its frame packets
                        # with this thread's decoder, which the failed frame left mid-way
                        dec.renew()
                    if slab.n:
                        yield slab
                    if outcome == INFLATE_BAD_HEADER:
                        raise self._bad_header(at, d1, d2)
                    raise self.error(
                        f"EVTS packet of stream {_i32_at(block, pos)}: LZ4 frame does not decompress: "
                        f"{_frame_reason(d1, d2)}",
                        offset=at,
                    )
        self._check_after_packets()

    def _next_block(self, f, block: np.ndarray, block_at: int, pos: int, valid: int):
        """The file bytes from the next packet on: a memory map of the file where it can be had.

        Mapping instead of reading saves copying every byte once (~1.5 ns/event);
        a window of the file at a time keeps the resident memory bounded.
        """
        if self._map_failed:
            return self._refill(f, block, block_at, pos, valid)
        at = block_at + pos
        rest = valid - pos
        need = 8 + _i32_at(block, pos + 4) if rest >= 8 else 8
        base = at - at % mmap.ALLOCATIONGRANULARITY
        length = min(max(_RUN_BLOCK_BYTES, at - base + need), self._data_end - base)
        if length < at - base + need:
            raise self.error(
                f"file ends inside a packet header ({self._data_end - at} of 8 bytes; truncated)", offset=at
            )
        try:
            # a mapped page that the file no longer has would kill the process (SIGBUS),
            # so a file that shrank since it was opened is an error here, before mapping
            size_now = os.fstat(f.fileno()).st_size
            if size_now < base + length:
                raise self.error(
                    f"file shrank to {size_now} bytes while being read ({self._size} when opened)", offset=size_now
                )
            window = _map_window(f.fileno(), length, base)
        except (OSError, ValueError, OverflowError, TypeError):
            self._map_failed = True  # a pipe, a special file, no mmap here: read it instead
            return self._refill(f, block, block_at, pos, valid)
        # the array keeps the window mapped; dropping it unmaps
        return np.frombuffer(window, np.uint8), base, at - base, length

    def _refill(self, f, block: np.ndarray, block_at: int, pos: int, valid: int):
        """Move the unread rest of ``block`` to its front and read on; grow it for a longer packet."""
        rest = valid - pos
        need = 8 + _i32_at(block, pos + 4) if rest >= 8 else 8
        size = max(need, min(_RUN_BLOCK_BYTES, self._data_end - block_at - pos))
        if size > block.shape[0] or not block.flags.writeable:
            grown = np.empty(max(size, block.shape[0]), np.uint8)
            grown[:rest] = block[pos:valid]
            block = grown
        else:
            block[:rest] = block[pos:valid]
        block_at += pos
        want = min(block.shape[0], self._data_end - block_at) - rest
        if want <= 0 or block_at + rest + want < block_at + need:
            # only a partial header is left before the end of the packets
            raise self.error(f"file ends inside a packet header ({rest} of 8 bytes; truncated)", offset=block_at)
        try:
            got = f.readinto(memoryview(block)[rest : rest + want])
        except OSError as e:
            raise self.error(f"cannot read: {e.strerror or e}", offset=block_at + rest) from None
        if got < want:
            raise self.error(
                f"file ends at byte {block_at + rest + got}, {self._size} expected (truncated while reading)",
                offset=block_at + rest + got,
            )
        return block, block_at, 0, rest + want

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
