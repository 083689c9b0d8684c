"""LZ4 frame decompression into NumPy buffers, calling liblz4's ``LZ4F_decompress`` directly.

Why not ``lz4.frame.decompress``: on the machines we measure on, python-lz4's
wrapper delivers ~1.45 GB/s while the same library's ``LZ4F_decompress`` writing
into one preallocated buffer delivers ~2.6 GB/s (16-byte AEDAT4 events: 11 vs
6.3 ns/event). The wrapper decodes into a growing buffer of its own and copies;
here the output is allocated once — at the frame's content size when the header
carries one (evsort's writer stores it), else at an estimate that grows
geometrically (DV's frames carry no size).

The library is python-lz4's own extension module (it exports the ``LZ4F_*``
symbols), so no system library is needed; a system ``liblz4`` is the second
choice. When neither offers the symbols, :func:`available` is False and callers
use ``lz4.frame``. Kernels call it through its address (:func:`frame_into`,
without the GIL, so several threads can decompress at once); :func:`decompress`
is that call for Python, with one decompression context per thread.

Checksums present in a frame (content or block) are verified, as liblz4 does by
default; DV's recorders write frames without them.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import re
import threading
import weakref

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

#: LZ4 frame magic number (little-endian 0x184D2204)
MAGIC = b"\x04\x22\x4d\x18"
_LZ4F_VERSION = 100
#: first output size guess for frames without a content size, as a multiple of the input
_GUESS_RATIO = 4
#: LZ4F blockSizeID -> largest block (0 is the default, 64 KiB)
_BLOCK_BYTES = {0: 64 << 10, 4: 64 << 10, 5: 256 << 10, 6: 1 << 20, 7: 4 << 20}


class LZ4FrameError(ValueError):
    """A frame that does not decompress: corrupt, truncated, or followed by stray bytes."""


_NEEDED = ("LZ4F_createDecompressionContext", "LZ4F_freeDecompressionContext", "LZ4F_decompress",
           "LZ4F_isError", "LZ4F_getErrorName")


def _load():
    candidates = []
    try:
        import lz4.frame._frame as ext

        candidates.append(ext.__file__)
    except ImportError:  # pragma: no cover - lz4 is a dependency
        pass
    system = ctypes.util.find_library("lz4")
    if system:
        candidates.append(system)
    for name in candidates:
        try:
            lib = ctypes.CDLL(name)
        except OSError:
            continue
        if all(hasattr(lib, s) for s in _NEEDED) and lib.LZ4F_getVersion() >= _LZ4F_VERSION:
            break
    else:
        return None
    vp, szp = ctypes.c_void_p, ctypes.POINTER(ctypes.c_size_t)
    lib.LZ4F_createDecompressionContext.argtypes = [ctypes.POINTER(vp), ctypes.c_uint]
    lib.LZ4F_createDecompressionContext.restype = ctypes.c_size_t
    lib.LZ4F_freeDecompressionContext.argtypes = [vp]
    lib.LZ4F_freeDecompressionContext.restype = ctypes.c_size_t
    lib.LZ4F_decompress.argtypes = [vp, vp, szp, vp, szp, vp]
    lib.LZ4F_decompress.restype = ctypes.c_size_t
    lib.LZ4F_isError.argtypes = [ctypes.c_size_t]
    lib.LZ4F_isError.restype = ctypes.c_uint
    lib.LZ4F_getErrorName.argtypes = [ctypes.c_size_t]
    lib.LZ4F_getErrorName.restype = ctypes.c_char_p
    return lib


_LIB = _load()
_local = threading.local()


def available() -> bool:
    """Whether the direct path works on this machine (else use ``lz4.frame``)."""
    return _LIB is not None


class _Context:
    """One thread's decompression context, freed with the thread's locals."""

    def __init__(self):
        ptr = ctypes.c_void_p()
        r = _LIB.LZ4F_createDecompressionContext(ctypes.byref(ptr), _LZ4F_VERSION)
        if _LIB.LZ4F_isError(r):
            raise MemoryError("liblz4 could not create a decompression context")
        self.ptr = ptr
        weakref.finalize(self, _LIB.LZ4F_freeDecompressionContext, ptr)


def _reason(code: int) -> str:
    """liblz4's error name in words: ``ERROR_blockChecksum_invalid`` -> ``block checksum invalid``."""
    name = _LIB.LZ4F_getErrorName(code).decode().removeprefix("ERROR_")
    return re.sub(r"(?<=[a-z])(?=[A-Z])", " ", name).replace("_", " ").lower()


# -- from numba kernels -------------------------------------------------------------
# A kernel calls LZ4F_decompress through its address, passed in as a plain integer:
# numba cannot cache code that refers to a ctypes function object, but it can cache
# code that calls whatever address it is handed.


@intrinsic
def _call_decompress(typingctx, fn, ctx, dst, dst_size, src, src_size, opts):
    """``LZ4F_decompress(ctx, dst, &dst_size, src, &src_size, opts)`` through the address ``fn``."""
    sig = types.uint64(types.uint64, types.uint64, types.uint64, types.uint64, types.uint64, types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        i8p = ir.IntType(8).as_pointer()
        i64 = ir.IntType(64)
        fnty = ir.FunctionType(i64, [i8p, i8p, i64.as_pointer(), i8p, i64.as_pointer(), i8p])
        fptr = builder.inttoptr(args[0], fnty.as_pointer())
        cargs = [builder.inttoptr(a, ty) for a, ty in zip(args[1:], fnty.args)]
        return builder.call(fptr, cargs)

    return sig, codegen


#: :func:`frame_into` outcomes
FRAME_OK, FRAME_TRUNCATED, FRAME_NO_ROOM, FRAME_ERROR, FRAME_TRAILING = 0, 1, 2, 3, 4


@numba.njit(cache=True, nogil=True)
def frame_into(fn, ctx, src, dst, sizes, opts):
    """Decompress the one LZ4 frame that fills ``src`` into ``dst`` (uint8 arrays).

    ``fn`` and ``ctx`` are the addresses from :class:`FrameDecoder`; ``sizes`` is a
    uint64 scratch array of 2, ``opts`` the uint32[4] decompression options.
    Returns ``(outcome, bytes written, liblz4 result)``; after any outcome but
    :data:`FRAME_OK` the context must be renewed.
    """
    sizes[0] = dst.shape[0]
    sizes[1] = src.shape[0]
    r = _call_decompress(np.uint64(fn), np.uint64(ctx), np.uint64(dst.ctypes.data), np.uint64(sizes.ctypes.data),
                         np.uint64(src.ctypes.data), np.uint64(sizes.ctypes.data + 8), np.uint64(opts.ctypes.data))
    out = np.int64(sizes[0])
    if r > np.uint64(0xFFFFFFFFFFFFFF00):  # liblz4 errors are -1 .. -n as size_t
        return FRAME_ERROR, out, r
    if r != 0:
        return (FRAME_NO_ROOM if out == dst.shape[0] else FRAME_TRUNCATED), out, r
    if np.int64(sizes[1]) != src.shape[0]:
        return FRAME_TRAILING, out, np.uint64(src.shape[0] - np.int64(sizes[1]))
    return FRAME_OK, out, r


class FrameDecoder:
    """A decompression context for :func:`frame_into`, owned by one reader (one thread at a time)."""

    def __init__(self):
        if _LIB is None:
            raise RuntimeError("liblz4's frame API is not available")
        self.fn = ctypes.cast(_LIB.LZ4F_decompress, ctypes.c_void_p).value
        self.sizes = np.zeros(2, np.uint64)
        # stableDst: the kernel's output buffer does not move during a frame
        self.opts = np.array([1, 0, 0, 0], np.uint32)
        self._ctx = None
        self.renew()

    def renew(self) -> None:
        """A fresh context, after a failed frame (liblz4 1.9.4's reset keeps the failed
        frame's content size, which then breaks the next frame that has none)."""
        self._ctx = _Context()
        self.ctx = self._ctx.ptr.value

    def kernel_fields(self) -> tuple:
        """``(fn, ctx, sizes, opts)``: what a kernel needs to call :func:`frame_into` with this context."""
        return self.fn, self.ctx, self.sizes, self.opts

    @staticmethod
    def reason(result: int) -> str:
        """The words for a liblz4 error result of :func:`frame_into`."""
        return _reason(int(result))


def thread_decoder() -> FrameDecoder:
    """This thread's decoder (frames are decoded whole, so readers in one thread can share it)."""
    dec = getattr(_local, "decoder", None)
    if dec is None:
        dec = _local.decoder = FrameDecoder()
    return dec


def decompress(data) -> memoryview:
    """Decompress exactly one LZ4 frame that fills ``data`` (bytes-like).

    Returns the decompressed bytes as a ``memoryview`` of a fresh NumPy buffer.
    Raises :class:`LZ4FrameError` for a corrupt or truncated frame, a checksum
    mismatch, or bytes after the frame's end. Each thread has its own context.
    """
    src = np.frombuffer(data, np.uint8)
    head = bytes(memoryview(data)[:14])  # the frame header's fields, read from bytes (not numpy scalars)
    n_src = src.shape[0]
    if n_src < 7 or head[:4] != MAGIC:
        raise LZ4FrameError("not an LZ4 frame (bad magic number)" if n_src >= 4 else "frame header is truncated")
    flg, bd = head[4], head[5]
    # the content size, when the writer stored it (FLG bit 3), follows the BD byte
    known = bool(flg & 0x08) and n_src >= 14
    size = int.from_bytes(head[6:14], "little") if known else max(_GUESS_RATIO * n_src, 1 << 16)
    if known and size > (n_src << 8) + (1 << 16):  # LZ4 packs at most 255:1
        raise LZ4FrameError(f"frame header announces {size} bytes from {n_src} compressed bytes (corrupt header)")
    # liblz4 decodes a block straight into the output only while a whole block still
    # fits behind it; otherwise it decodes into its own buffer and copies (~40 % slower)
    slack = _BLOCK_BYTES.get((bd >> 4) & 7, _BLOCK_BYTES[7])
    dec = thread_decoder()
    while True:
        out = np.empty(size + slack, np.uint8)
        outcome, m, r = frame_into(dec.fn, dec.ctx, src, out, dec.sizes, dec.opts)
        if outcome == FRAME_OK:
            if known and m != size:
                raise LZ4FrameError(f"frame holds {m} bytes, its header announces {size}")
            return memoryview(out)[:m]
        dec.renew()  # a failed frame leaves the context mid-way
        if outcome == FRAME_NO_ROOM and not known and size < (n_src << 8):
            size *= 2  # LZ4 packs at most 255:1
            continue
        if outcome == FRAME_NO_ROOM:
            raise LZ4FrameError("frame holds more data than its header's content size")
        if outcome == FRAME_TRAILING:
            raise LZ4FrameError(f"{int(r)} bytes follow the LZ4 frame")
        if outcome == FRAME_TRUNCATED:
            raise LZ4FrameError("frame is truncated")
        raise LZ4FrameError(_reason(int(r)))
