"""Packet compression of AEDAT 4.0: every packet (and the file data table) is one
independent LZ4 frame or Zstandard frame, or stored raw.

The IOHeader's ``compression`` enum: 0 NONE, 1 LZ4, 2 LZ4_HIGH, 3 ZSTD, 4 ZSTD_HIGH
(the ``_HIGH`` variants differ only in the level the writer used).
"""

from __future__ import annotations

import lz4.frame
import zstandard

from ...aedat4_plain import COMPRESSION_NAMES, CodecError, decompress_lz4_python, decompress_zstd
from . import _lz4frame

COMPRESSION_CODES = {v: k for k, v in COMPRESSION_NAMES.items()}

# Levels for writing: LZ4 fast mode, LZ4HC's default level, zstd's default and a high level.
_LZ4_LEVEL = {1: 0, 2: 9}
_ZSTD_LEVEL = {3: 3, 4: 19}


def compression_code(name: str) -> int:
    """Enum value for a compression name such as ``"lz4"`` or ``"zstd_high"`` (case-insensitive)."""
    key = str(name).upper().replace("-", "_")
    if key not in COMPRESSION_CODES:
        raise ValueError(
            f"unknown AEDAT4 compression {name!r}; choose one of {', '.join(n.lower() for n in COMPRESSION_CODES)}"
        )
    return COMPRESSION_CODES[key]


class Decompressor:
    """Decompresses packets of one file; safe to call from several threads at once."""

    __slots__ = ("code",)

    def __init__(self, code: int):
        if code not in COMPRESSION_NAMES:
            raise ValueError(f"unknown compression code {code}")
        self.code = code

    def __call__(self, data: bytes) -> bytes:
        if self.code == 0:
            return data
        if self.code in (1, 2):
            return decompress_lz4_checked(data)
        return decompress_zstd(data)


def decompress_lz4_checked(data) -> bytes | memoryview:
    """LZ4-frame decompression that also rejects data trailing the frame.

    Uses liblz4 directly (:mod:`._lz4frame`, ~1.8x faster) when it can, else python-lz4.
    """
    if _lz4frame.available():
        try:
            return _lz4frame.decompress(data)
        except _lz4frame.LZ4FrameError as e:
            raise CodecError(f"LZ4 frame does not decompress: {e}") from None
    return decompress_lz4_python(data)


class Compressor:
    """Compresses packets for writing."""

    def __init__(self, code: int):
        if code not in COMPRESSION_NAMES:
            raise ValueError(f"unknown compression code {code}")
        self.code = code
        self._zstd = (
            zstandard.ZstdCompressor(level=_ZSTD_LEVEL[code], write_content_size=True) if code in (3, 4) else None
        )

    def __call__(self, data) -> bytes:
        if self.code == 0:
            return bytes(data)
        if self.code in (1, 2):
            # the content size lets readers allocate the output once
            return lz4.frame.compress(data, compression_level=_LZ4_LEVEL[self.code], store_size=True)
        return self._zstd.compress(data)
