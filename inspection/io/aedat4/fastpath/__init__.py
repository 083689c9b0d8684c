"""AEDAT4 reading in two ways: compiled fast paths, and the checked paths they fall back to.

Three steps of reading an AEDAT 4.0 file have two implementations each:

=================  =======================================  =============================================
step               fast path (numba kernels)                checked path (Python)
=================  =======================================  =============================================
header             :func:`._header_scan.scan_header`:        :meth:`.header.HeaderPaths._read_header_checked`:
                   magic, length, every IOHeader offset     ``_schema.decode_header`` (flatbuffer decoder)
                   and the infoNode in one call             then :func:`._info.parse_info`
infoNode XML       :func:`._info_scan.scan_info` (inside    :func:`._info.parse_info` (``xml.etree``)
                   ``scan_header``): DV's layout only
event packets      :meth:`.events.EventPaths._chunks_by_    :meth:`.events.EventPaths._chunks_by_packet`:
                   runs`: ``_event_runs.inflate_packets``   one packet at a time, ``lz4.frame`` /
                   and ``unpack_packets`` over many         ``zstandard``, ``_schema`` decoders
                   packets (LZ4 through liblz4, or raw)
=================  =======================================  =============================================

The contract
------------
1. **The checked path is the definition.** It reads every file the format
   allows and names every problem (a :class:`~evsort.inspection.errors.FormatError`
   with the byte offset). Behaviour is specified, documented and tested there.
2. **A fast path only accepts.** It takes input it can handle exactly — a
   clean header of DV's layout, LZ4 or raw packets, stream ids below 65 536 —
   and *declines* everything else (``scan_header`` returns a negative code,
   :meth:`~.events.EventPaths._runs_possible` is False), without raising and
   without side effects; the checked path then reads the same bytes from the
   start. Where a fast path must report a problem itself (the runs path meets a
   damaged packet after it handed chunks on), it reports what the checked path
   reports — the same text at the same offset, through the reader's
   ``_bad_header``/``_packet_error``.
3. **Both give the same result.** Same stream descriptions, chunks, events,
   side streams, ``packet_offsets``/``packet_starts``/``byte_offset`` extras and
   errors (text and offset) on every input. The tests hold them to it by running
   both on the same files — real recordings, writer round trips, mutated and
   truncated bytes: ``tests/inspection/io/test_aedat4_header_scan.py`` (switch:
   monkeypatch :data:`.header.scan_header` to return ``DECLINED``),
   ``test_aedat4_info.py`` (``_scanned`` against ``_parsed``) and
   ``test_aedat4_runs.py`` (switch: ``Aedat4Reader._runs_possible`` → False).
4. **The choice is made here, once per file**: :meth:`.header.HeaderPaths._read_header`
   and :meth:`.events.EventPaths._event_body`. The reader
   (:class:`~evsort.inspection.io.aedat4.Aedat4Reader`) calls those two and
   nothing else of this package's paths.
5. **Speed is the fast path's only reason.** A change that makes a fast path
   slower than its checked twin, or that needs a case the checked path lacks,
   goes to the checked path instead. Kernels that embed other files' kernels
   declare it (:func:`~evsort.inspection.numba_cache.drop_stale_cache`).

What a step needs from the reader is listed on its mixin
(:class:`.header.HeaderPaths`, :class:`.events.EventPaths`); the reader keeps
what both ways share: the packet framing (``_raw_packets``), decompression
(``_inflate``), the side-packet decoders and the error builders.
"""

from .events import EventPaths
from .header import HeaderPaths

__all__ = ["EventPaths", "HeaderPaths"]
