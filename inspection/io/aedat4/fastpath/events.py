"""The event packets' two paths: decoded in runs by compiled kernels, else one packet at a time (see :mod:`.`)."""

from __future__ import annotations

import mmap
import os
from collections import deque
from typing import TYPE_CHECKING, Iterator

import numpy as np

from ....events import RecordingChunk
from .. import _lz4frame
from .._flatbuffers import FlatbufferError, root_error
from .._lz4frame import FRAME_ERROR, FRAME_TRAILING, FrameDecoder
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
from ._info import KNOWN_TYPES

if TYPE_CHECKING:  # _pending imports ._info of this package
    from .._pending import PendingChunk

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




class EventPaths:
    """The reader's event step: :meth:`_event_body` picks :meth:`_chunks_by_runs` or :meth:`_chunks_by_packet`.

    Both fill the same :class:`~.._pending.PendingChunk` and yield the chunks that
    became full. From the reader they use the header's fields (``_compression``,
    ``_by_id``, ``_chosen``, ``_wanted``, ``_width``, ``_height``, ``_data_start``,
    ``_data_end``, ``_size``) and its shared packet steps: ``_open_at_packets``,
    ``_raw_packets``/``_packets`` (framing and decompression in Python), ``_inflate``,
    ``_side_packet``, ``_packet_error``, ``_bad_header``, ``_check_after_packets``
    and ``error``.
    """

    def _event_body(self, pending: PendingChunk) -> Iterator[RecordingChunk]:
        """The path this file takes: in runs when :meth:`_runs_possible`, else packet by packet."""
        return self._chunks_by_runs(pending) if self._runs_possible() else self._chunks_by_packet(pending)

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
        sensor = (self._width, self._height)
        records = (rec_at, rec_k)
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
                        (data, entries), i, n, kinds, done, (pending.t, pending.x, pending.y, pending.p), pending.k,
                        sensor, pending.last_t, records)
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
                    (block, valid, block_at), pos, end, kinds, compressed, (fn, dec.ctx if dec else 0, sizes, opts),
                    (slab.data, slab.entries), slab.used, slab.n)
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
