"""Decoding AEDAT4 event packets in runs: one kernel call for many packets.

DV writes an event packet every few milliseconds, ~2000 events each. At that
size the Python work per packet (a file read, a decompression call, an unpack
call, bookkeeping: ~20 µs) costs as much as decompressing it. Two kernels take
over instead, each called once for many packets:

* :func:`inflate_packets` walks the packet headers in a block of the file and
  decompresses every event packet (LZ4 through liblz4, see :mod:`.._lz4frame`,
  or stored raw) into a *slab*, listing each in the slab's entries; packets of
  other wanted streams (frames, IMU, triggers) are copied into the slab as they
  are, for Python to decode; packets of other streams are skipped.
* :func:`unpack_packets` splits the slab's event packets into the chunk's
  columns and returns at a packet of another stream, when the chunk is full,
  or at the end of the slab.

The two can run in different threads (decompression is most of the work), so
that a slab is decompressed while the one before is unpacked.
"""

from __future__ import annotations

import numba
import numpy as np

from ....numba_cache import drop_stale_cache
from .. import _flatbuffers, _lz4frame, _schema
from .._lz4frame import FRAME_NO_ROOM, FRAME_OK, frame_into
from .._schema import unpack_event_packet

# what a stream id is to the kernels (``kinds[sid]``)
KIND_UNDECLARED, KIND_SKIP, KIND_EVENTS, KIND_SIDE = -1, 0, 1, 2

# why :func:`inflate_packets` returned
INFLATE_BLOCK_END = 0  #: the next packet is not wholly in the block: read on
INFLATE_SLAB_FULL = 1  #: the slab has no room for the next packet: hand it on
INFLATE_DATA_END = 2  #: every packet is read
INFLATE_NO_ROOM = 3  #: an empty slab is too small for the next packet (``d1`` = bytes wanted): grow it
INFLATE_BAD_HEADER = 4  #: the packet header at ``pos`` is corrupt (``d1`` = stream id, ``d2`` = length)
INFLATE_BAD_FRAME = 5  #: decompression failed (``d1`` = frame outcome, ``d2`` = liblz4 result)

# why :func:`unpack_packets` returned
UNPACK_SLAB_END = 0  #: every entry is unpacked
UNPACK_SIDE = 1  #: entry ``i`` is a packet of another stream
UNPACK_FULL = 2  #: the columns are full; ``done`` events of entry ``i`` are unpacked (``d1`` = its events)
UNPACK_BAD_PACKET = 3  #: flatbuffer error in entry ``i`` (``d1`` = code, ``d2`` = byte in the packet)
UNPACK_RECORDS_FULL = 4  #: ``rec_at``/``rec_k`` are full: take them and call again

#: an entry: file offset of the packet, stream id, start and length of its bytes in the slab
ENTRY_FIELDS = 4


@numba.njit(cache=True, nogil=True)
def _i32(b, i):
    v = np.int64(b[i]) | (np.int64(b[i + 1]) << 8) | (np.int64(b[i + 2]) << 16) | (np.int64(b[i + 3]) << 24)
    return v - (np.int64(1) << 32) if v >= np.int64(1) << 31 else v


@numba.njit(cache=True, nogil=True)
def inflate_packets(window, pos, data_end, kinds, compressed, decoder, dest, used, n):
    """Decompress packets from ``block[pos:valid]`` into ``slab`` until the block or the slab runs out.

    Parameters
    ----------
    window : tuple
        ``(block, valid, block_at)``: file bytes (uint8) of which ``valid`` hold data; ``block[0]`` is file byte
        ``block_at``.
    pos : int
        Index in ``block`` of the next packet header.
    data_end : int
        File offset where the packets end (the data table, or the end of the file).
    kinds : ndarray, int8
        ``KIND_*`` of each stream id (ids past its end are undeclared).
    compressed : bool
        LZ4 frames (else raw flatbuffers).
    decoder : tuple
        ``(fn, ctx, sizes, opts)``: the :class:`~._lz4frame.FrameDecoder`'s fields (unused when not compressed).
    dest : tuple
        ``(slab, entries)``: ``slab`` (uint8) receives the packets' bytes from ``used`` on (8-byte aligned each),
        ``entries`` (int64, (m, 4)) one row per packet from row ``n`` on (see :data:`ENTRY_FIELDS`).

    Returns
    -------
    tuple
        ``(outcome, pos, used, n, d1, d2)``: an ``INFLATE_*`` code, the next
        packet's index in ``block``, the slab's fill, its entries and two details.
        After :data:`INFLATE_BAD_FRAME` and after :data:`INFLATE_NO_ROOM` of a
        compressed packet the decompression context must be renewed.
    """
    block, valid, block_at = window
    fn, ctx, sizes, opts = decoder
    slab, entries = dest
    while True:
        at = block_at + pos
        if at >= data_end:
            return INFLATE_DATA_END, pos, used, n, 0, 0
        if pos + 8 > valid:
            return INFLATE_BLOCK_END, pos, used, n, 0, 0
        sid = _i32(block, pos)
        size = _i32(block, pos + 4)
        if size < 0 or at + 8 + size > data_end:
            return INFLATE_BAD_HEADER, pos, used, n, sid, size
        if pos + 8 + size > valid:
            return INFLATE_BLOCK_END, pos, used, n, 0, 0
        kind = kinds[sid] if 0 <= sid < kinds.shape[0] else KIND_UNDECLARED
        if kind == KIND_UNDECLARED:
            return INFLATE_BAD_HEADER, pos, used, n, sid, size
        if kind == KIND_SKIP:
            pos += 8 + size
            continue
        if n == entries.shape[0]:
            return INFLATE_SLAB_FULL, pos, used, n, 0, 0
        payload = block[pos + 8 : pos + 8 + size]
        if kind == KIND_SIDE or not compressed:
            if used + size > slab.shape[0]:
                return (INFLATE_SLAB_FULL, pos, used, n, 0, 0) if n else (INFLATE_NO_ROOM, pos, used, n, size, 0)
            slab[used : used + size] = payload
            m = size
        else:
            # DV's frames do not say how much they hold; LZ4 rarely packs events
            # more than 4:1, and a frame that needs more room is decoded again
            if n and slab.shape[0] - used < 4 * size + 65536:
                return INFLATE_SLAB_FULL, pos, used, n, 0, 0
            outcome, m, r = frame_into(fn, ctx, payload, slab[used:], sizes, opts)
            if outcome == FRAME_NO_ROOM:
                if n:
                    return INFLATE_SLAB_FULL, pos, used, n, -1, 0
                return INFLATE_NO_ROOM, pos, used, n, 2 * slab.shape[0], 0
            if outcome != FRAME_OK:
                return INFLATE_BAD_FRAME, pos, used, n, outcome, np.int64(r)
        entries[n, 0] = at
        entries[n, 1] = sid
        entries[n, 2] = used
        entries[n, 3] = m
        n += 1
        used += (m + 7) & ~7
        pos += 8 + size


@numba.njit(cache=True, nogil=True)
def unpack_packets(run, i, n, kinds, done, columns, k, sensor, last, records):
    """Unpack the event packets of ``entries[i:n]`` into the columns from ``k`` on.

    ``run`` is ``(slab, entries)`` as :func:`inflate_packets` filled them, ``columns`` the chunk's ``(t, x, y, p)``
    and ``sensor`` its ``(width, height)``. ``done`` events of entry ``i`` were unpacked before (after
    :data:`UNPACK_FULL`). Records, per packet with events unpacked, its file offset and first column index in
    ``records = (rec_at, rec_k)``. Returns ``(outcome, i, k, last, bad, records, done, d1, d2)`` with an
    ``UNPACK_*`` code.
    """
    slab, entries = run
    t, x, y, p = columns
    width, height = sensor
    rec_at, rec_k = records
    bad = False
    nrec = 0
    while i < n:
        if kinds[entries[i, 1]] != KIND_EVENTS:
            return UNPACK_SIDE, i, k, last, bad, nrec, done, 0, 0
        if nrec == rec_at.shape[0]:
            return UNPACK_RECORDS_FULL, i, k, last, bad, nrec, done, 0, 0
        start = entries[i, 2]
        buf = slab[start : start + entries[i, 3]]
        code, where, m_all, m, b, last = unpack_event_packet(buf, done, t, x, y, p, k, width, height, last)
        if code:
            return UNPACK_BAD_PACKET, i, k, last, bad, nrec, done, code, where
        if m:
            rec_at[nrec] = entries[i, 0]
            rec_k[nrec] = k
            nrec += 1
            k += m
            bad |= b
            done += m
        if done < m_all:
            return UNPACK_FULL, i, k, last, bad, nrec, done, m_all, 0
        done = 0
        i += 1
    return UNPACK_SLAB_END, i, k, last, bad, nrec, done, 0, 0


# both kernels embed kernels of these files (see drop_stale_cache)
drop_stale_cache([inflate_packets, unpack_packets], [_lz4frame.__file__, _schema.__file__, _flatbuffers.__file__])
