"""Streaming machinery shared by the Prophesee RAW readers (EVT 2.0 and EVT 3.0).

A RAW file is a ``%`` text header (see :mod:`._prophesee_header`) followed by
little-endian words: 32-bit for EVT 2.0, 16-bit for EVT 3.0. Both encodings are
stateful (a time base, and for EVT 3.0 a row and a vector base), so the
format-specific numba kernel decodes one block of words into preallocated
columns and keeps its state in a small int64 array between calls. The reader
reads the file into one reusable buffer, one block at a time, so memory stays
bounded whatever the file's length.

Kernel contract (both encodings)::

    n_events, n_triggers, next_word = kernel(words, start, state,
                                             t, x, y, p, trig_t, trig_kind)

decodes ``words[start:]`` until the words run out or the output columns could
overflow, and returns how far it got. ``state`` slots are listed in
:data:`STATE_SLOTS`. Kernels do not validate: the reader checks each chunk in
one vectorised pass (time order, pixel bounds) and, only when that fails,
re-decodes the call to name the exact word (:meth:`PropheseeRawReader._locate`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Callable, ClassVar, Iterator

import numba
import numpy as np

from ..events import Events, RecordingChunk, Triggers
from ._prophesee_header import PropheseeHeader, read_header, sniffed_header
from .base import Reader, StreamInfo

#: Words read from the file per block (128 KiB of EVT 3.0, 256 KiB of EVT 2.0).
BLOCK_WORDS = 1 << 16
#: Events per chunk at most. Far below MAX_CHUNK_EVENTS on purpose: a chunk's
#: columns (~0.8 MiB) stay in cache and in memory the allocator recycles, which
#: makes decoding about twice as fast as filling fresh 1M-event columns.
CHUNK_EVENTS = 1 << 16
#: Capacity of the trigger columns per kernel call.
TRIGGER_CAPACITY = 1 << 12

# Slots of the decoder state array. Kernels use slots 0-7 for their own time
# base / address state; the shared bookkeeping lives at fixed indices.
S_SKIPPED = 8  #: words skipped before the first time base word
S_IGNORED = 9  #: words of reserved/unknown types
S_NONCD = 10  #: events dropped because they are not CD events (EVT 3.0 EM rows, or before any row)
STATE_SIZE = 11

STATE_SLOTS = {
    "skipped_before_time": S_SKIPPED,
    "ignored_words": S_IGNORED,
    "non_cd_events": S_NONCD,
}

_T_MIN = int(np.iinfo(np.int64).min)
#: RAW encodings with a reader here
_DECODED_VERSIONS = ("2.0", "3.0")

#: How trigger ``kind`` codes are built from a RAW EXT_TRIGGER word.
TRIGGER_KIND_DOC = "2 * channel id + edge (1 rising, 0 falling)"


def new_state() -> np.ndarray:
    """A fresh decoder state: no time base yet."""
    s = np.zeros(STATE_SIZE, dtype=np.int64)
    s[0] = -1  # time high not yet seen (both encodings keep it in slot 0)
    return s


@numba.njit(cache=True, nogil=True)
def columns_clean(t, x, y, n, t_prev, width, height):
    """Whether the first ``n`` events keep time order (from ``t_prev``) and lie inside the sensor.

    No early exit, so the loop vectorises; :meth:`Events.first_problem` finds
    the culprit when this says no.
    """
    bad = False
    last = t_prev
    for i in range(n):
        ti = t[i]
        bad |= (ti < last) | (x[i] >= width) | (y[i] >= height)
        last = ti
    return not bad


@numba.njit(cache=True, nogil=True)
def column_max(a, start, stop, current):
    """Largest value of ``a[start:stop]`` and ``current``."""
    m = current
    for i in range(start, stop):
        if a[i] > m:
            m = a[i]
    return m


class PropheseeRawReader(Reader):
    """Base of the EVT 2.0 and EVT 3.0 readers: header checks, block streaming, errors with offsets.

    Subclasses set :attr:`evt_version` (``"2.0"`` or ``"3.0"``), :attr:`word_dtype`
    and :attr:`kernel`.
    """

    extensions: ClassVar[tuple[str, ...]] = (".raw",)
    has_magic: ClassVar[bool] = True
    evt_version: ClassVar[str] = ""
    word_dtype: ClassVar[np.dtype]
    #: the numba block decoder (see module docstring)
    kernel: ClassVar[Callable]
    #: ``(words, start, state) -> (index, time, high)``: a word where decoding can start afresh (seek points)
    resume_kernel: ClassVar[Callable]
    #: low bits of a seek token that hold the word index; the encoding's state (``high``) sits above
    token_word_bits: ClassVar[int]

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        hdr = sniffed_header(head)
        if hdr is None or not hdr.lines:
            return False
        version = hdr.evt_version()
        if version == cls.evt_version:
            return True
        # A RAW header that names no encoding, or one evsort does not decode
        # (EVT 2.1, EVT 4.0, ...): the EVT 2.0 reader claims it, so that opening
        # it says what is missing or unsupported instead of "unknown format".
        if cls.evt_version != "2.0" or version in _DECODED_VERSIONS:
            return False
        if version is not None:
            return bool(re.fullmatch(r"\d+\.\d+", version))
        return not hdr.is_dat() and _looks_like_raw(hdr, path)

    def __init__(self, path, *, repair: bool = False):
        super().__init__(path, repair=repair)
        hdr = read_header(self.path, kind="RAW", head=self.sniffed_head, size=self.file_stat.st_size)
        self.header: PropheseeHeader = hdr
        version = hdr.evt_version()
        name = f"EVT {self.evt_version}"
        if version is None:
            raise self.error(
                "RAW header has no '% evt' or '% format' line, so the encoding (EVT 2.0 or 3.0) is unknown; "
                "add '% evt 2.0' or '% evt 3.0' to the header (a text line before the data)",
                offset=0,
            )
        if version != self.evt_version:
            if version not in _DECODED_VERSIONS:
                raise self.error(
                    f"header says EVT {version}: evsort decodes RAW EVT 2.0 and EVT 3.0 only "
                    "(convert the file with Metavision, e.g. metavision_file_to_dat)",
                    offset=0,
                )
            other = {"2.0": "evt2", "3.0": "evt3"}[version]
            raise self.error(f"header says EVT {version}, not {name}: open it as {other}", offset=0)
        self.data_offset = hdr.length
        self.file_bytes = hdr.file_size
        wb = self.word_dtype.itemsize
        self.word_bytes = wb
        tail = (self.file_bytes - self.data_offset) % wb
        self.n_words = (self.file_bytes - self.data_offset) // wb
        if tail and not repair:
            raise self.error(
                f"file ends inside a {8 * wb}-bit {name} word ({tail} trailing byte(s)): truncated file; "
                "use --repair to ignore them",
                offset=self.file_bytes - tail,
            )
        if tail:
            self.repaired["truncated final word"] = 1
        #: words of reserved types, and words skipped before the first time base (filled while streaming)
        self.stats: dict[str, int] = {}
        meta = hdr.metadata()
        meta["encoding"] = name
        meta["header_bytes"] = hdr.length
        meta["trigger_kind"] = TRIGGER_KIND_DOC
        size = hdr.sensor_size()
        if size is not None:
            width, height, source = size
        else:
            width, height = self._scan_sensor_size()
            source = "scan"
        meta["sensor_size_source"] = {
            "header": "header",
            "plugin": f"plugin {hdr.get('plugin_name')}",
            "scan": "scan (header names no size: largest x/y seen + 1)",
        }[source]
        self.info = StreamInfo(
            path=str(self.path),
            format=self.format,
            width=width,
            height=height,
            streams=["events", "triggers"],
            metadata=meta,
        )

    # seeking: a token is a word index, plus the decoder state there in the bits above it ---------
    @staticmethod
    def _resume_state(high: int, state: np.ndarray) -> None:
        """Put the state packed in a token's ``high`` bits into a fresh decoder ``state``."""
        raise NotImplementedError  # each encoding defines it

    def resume_points(self, chunk: RecordingChunk) -> tuple[np.ndarray, np.ndarray] | None:
        point = chunk.extra.get("resume_point")
        if point is None:
            return None
        return np.array([point[0]], np.int64), np.array([point[1]], np.int64)

    def resume_at(self, token: int) -> None:
        token = int(token)
        word = token & ((1 << self.token_word_bits) - 1)
        if token < 0 or word >= self.n_words:
            raise self.error(f"seek point {token} lies outside the {self.n_words} words of data")
        self._resume_token = token

    def _resume_point(self, words: np.ndarray, start: int, before: np.ndarray, word0: int):
        """``(time, token)`` of a word from ``words[start]`` on where decoding can start afresh, or None."""
        k, t, high = type(self).resume_kernel(words, start, before)
        if k < 0:
            return None
        word = word0 + int(k)
        if word >= 1 << self.token_word_bits:
            return None
        return int(t), (int(high) << self.token_word_bits) | word

    # streaming ---------------------------------------------------------------------
    def _blocks(self, state: np.ndarray, capacity: int, first_word: int = 0) -> Iterator[tuple]:
        """Decode the file block by block.

        Yields ``(byte_offset, columns, n_events, n_triggers, words, start, state_before)``;
        ``words[start:]`` and ``state_before`` let :meth:`_locate` re-decode the
        call when one of its events turns out to be bad. ``first_word``: where to
        begin (a seek point).
        """
        wb = self.word_bytes
        small = self.header.whole_file
        if small is not None and self.n_words <= BLOCK_WORDS:
            # The header read took the whole (small) file: decode it from memory, in
            # place when it is writable and aligned (the kernel then sees the array type
            # it always does), else from a copy (bytes from format detection, an odd header).
            words = np.frombuffer(small, dtype=self.word_dtype, count=self.n_words, offset=self.data_offset)
            if not (words.flags.writeable and words.flags.aligned):
                words = words.copy()
            yield from self._decode_block(words, 0, state, capacity, first_word)
            return
        buf = np.empty(min(BLOCK_WORDS, max(self.n_words, 1)) * wb, dtype=np.uint8)
        try:
            f = open(self.path, "rb")
        except OSError as e:
            raise self.error(f"cannot open: {e.strerror}") from None
        with f:
            f.seek(self.data_offset + first_word * wb)
            word0 = first_word
            while word0 < self.n_words:
                want = min(BLOCK_WORDS, self.n_words - word0)
                got = f.readinto(memoryview(buf)[: want * wb])
                if got < want * wb:
                    raise self.error("file shrank while reading", offset=self.data_offset + word0 * wb + got)
                yield from self._decode_block(buf[: want * wb].view(self.word_dtype), word0, state, capacity)
                word0 += want

    def _decode_block(self, words: np.ndarray, word0: int, state: np.ndarray, capacity: int,
                      pos: int = 0) -> Iterator[tuple]:
        """Decode one block (file words ``word0`` on, from ``words[pos]``) in calls of at most ``capacity`` events."""
        kernel = type(self).kernel
        want = len(words)
        while pos < want:
            # Most words carry at most one event: size the columns for the words
            # left (the kernel stops early, and continues next call, if vectors fill them).
            cap = min(capacity, want - pos + 12)
            cols = (
                np.empty(cap, np.int64),
                np.empty(cap, np.uint16),
                np.empty(cap, np.uint16),
                np.empty(cap, np.int8),
                np.empty(TRIGGER_CAPACITY, np.int64),
                np.empty(TRIGGER_CAPACITY, np.int16),
            )
            before = state.copy()
            n, nt, nxt = kernel(words, pos, state, *cols)
            yield self.data_offset + (word0 + pos) * self.word_bytes, cols, int(n), int(nt), words, pos, before
            pos = int(nxt)

    def _chunks(self) -> Iterator[RecordingChunk]:
        w, h = self.info.width, self.info.height
        state = new_state()
        first_word = 0
        token = getattr(self, "_resume_token", None)
        if token is not None:  # a seek point: its word, with the state the token carries
            first_word = token & ((1 << self.token_word_bits) - 1)
            type(self)._resume_state(token >> self.token_word_bits, state)
        t_prev = _T_MIN
        wb = self.word_bytes
        for offset, cols, n, nt, words, start, before in self._blocks(state, CHUNK_EVENTS, first_word):
            if n == 0 and nt == 0:
                continue
            point = self._resume_point(words, start, before, (offset - self.data_offset) // wb - start)
            t, x, y, p, tt, tk = cols
            ev = Events._trusted(t[:n], x[:n], y[:n], p[:n], w, h)  # the kernel's own columns
            # One vectorised pass checks the chunk; chunks() then skips its own check.
            clean = bool(columns_clean(t, x, y, n, t_prev, w, h))
            problem = None if clean else ev.first_problem(t_prev)
            if problem is not None and not self.repair:
                reason, k = problem
                word = self._locate(words, start, before, k, len(t))
                raise self.error(
                    f"{reason} (t={int(ev.t[k])} us, x={int(ev.x[k])}, y={int(ev.y[k])}, sensor {w}x{h}); "
                    "use --repair to drop such events",
                    offset=offset + (word - start) * self.word_bytes,
                )
            if n:
                t_prev = int(t[n - 1])
            trig = Triggers(tt[:nt].copy(), tk[:nt].copy()) if nt else None
            extra = {"byte_offset": offset, "validated": clean}
            if point is not None:
                extra["resume_point"] = point
            yield RecordingChunk(events=ev, triggers=trig, extra=extra)
        self.stats = {k: int(state[i]) for k, i in STATE_SLOTS.items()}

    def _locate(self, words: np.ndarray, start: int, before: np.ndarray, k: int, capacity: int) -> int:
        """Index in ``words`` of the word that produced event ``k`` of the call that began at ``start``.

        Bisects on how many words must be decoded (from the saved state) to
        produce more than ``k`` events; only runs on the error path.
        """
        kernel = type(self).kernel
        cols = (
            np.empty(capacity, np.int64),
            np.empty(capacity, np.uint16),
            np.empty(capacity, np.uint16),
            np.empty(capacity, np.int8),
            np.empty(TRIGGER_CAPACITY, np.int64),
            np.empty(TRIGGER_CAPACITY, np.int16),
        )
        lo, hi = start + 1, len(words)
        while lo < hi:
            mid = (lo + hi) // 2
            n = kernel(words[:mid], start, before.copy(), *cols)[0]
            if n > k:
                hi = mid
            else:
                lo = mid + 1
        return lo - 1

    def _scan_sensor_size(self) -> tuple[int, int]:
        """Decode the whole file once (bounded memory) for the largest x and y."""
        state = new_state()
        mx = my = -1
        for _, cols, n, *_rest in self._blocks(state, CHUNK_EVENTS):
            mx = column_max(cols[1], 0, n, mx)
            my = column_max(cols[2], 0, n, my)
        return int(mx) + 1, int(my) + 1


def _looks_like_raw(hdr: PropheseeHeader, path: Path) -> bool:
    keys = {k.lower() for k in hdr.fields}
    return bool(keys & {"plugin_name", "system_id", "serial_number", "integrator_name", "geometry"}) or (
        path.suffix.lower() == ".raw"
    )

