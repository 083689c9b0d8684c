"""The header's two paths: one compiled pass over a clean header, else the checked steps (see :mod:`.`)."""

from __future__ import annotations

import struct

import numpy as np

from .._flatbuffers import FlatbufferError
from .._schema import decode_header
from . import _info_scan as scan
from ._header_scan import MAGIC, MORE_BYTES, scan_header
from ._info import parse_info, scanned_rows, streams_from_rows

#: headers longer than this are corrupt, not real (DV's are a few KiB)
_MAX_HEADER = 64 << 20
#: bytes read at first for the header (DV's are ~3 KiB; a longer one is read on)
_HEAD_BYTES = 8 << 10


class HeaderPaths:
    """The reader's header step: :meth:`_read_header` (fast, falls back) and :meth:`_read_header_checked`.

    Both end in the reader's ``_take_header(code, table_position, streams, data_start)``
    and raise through its ``error(reason, offset=)``; ``sniffed_head`` is what format
    detection already read of the file (or None).
    """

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
