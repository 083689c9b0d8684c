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
:data:`STATE_SLOTS`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, ClassVar, Iterator

import numba
import numpy as np

from evsort.inspection.events import Events, RecordingChunk, Triggers
from evsort.inspection.io._prophesee_header import PropheseeHeader, parse_header, read_header
from evsort.inspection.io.base import Reader, StreamInfo

#: Words read from the file per block (128 KiB of EVT 3.0, 256 KiB of EVT 2.0).
BLOCK_WORDS = 1 << 16
#: Events per chunk at most. Far below MAX_CHUNK_EVENTS on purpose: a chunk's
#: columns (~0.8 MiB) stay in cache and in memory the allocator recycles, which
#: makes decoding about twice as fast as filling fresh 1M-event columns.
CHUNK_EVENTS = 1 << 16
#: Capacity of the trigger columns per kernel call.
TRIGGER_CAPACITY = 1 << 12

# Slots of the decoder state array. Kernels use the first ones for their own
# time base / address state; the shared bookkeeping lives at fixed indices.
S_LAST_T = 8  #: timestamp of the last event emitted (monotonicity check)
S_BAD_WORD = 9  #: file word index of the first event whose time went backwards, -1 if none
S_BAD_T = 10  #: that event's timestamp
S_SKIPPED = 11  #: words skipped before the first time base word
S_WORD0 = 12  #: file word index of ``words[0]`` (set by the reader per block)
S_IGNORED = 13  #: words of reserved/unknown types
S_NONCD = 14  #: events dropped because they are not CD events (EVT 3.0 EM addresses)
S_MAX_X = 15  #: largest x emitted (sensor-size scan)
S_MAX_Y = 16  #: largest y emitted
S_WIDTH = 17  #: sensor width (events at x >= width are flagged)
S_HEIGHT = 18  #: sensor height
S_BAD_PIX_WORD = 19  #: file word index of the first event outside the sensor, -1 if none
S_BAD_PIX_X = 20  #: its x
S_BAD_PIX_Y = 21  #: its y
STATE_SIZE = 22

STATE_SLOTS = {
    "last_t": S_LAST_T,
    "bad_word": S_BAD_WORD,
    "bad_t": S_BAD_T,
    "skipped_before_time": S_SKIPPED,
    "word0": S_WORD0,
    "ignored_words": S_IGNORED,
    "non_cd_events": S_NONCD,
    "max_x": S_MAX_X,
    "max_y": S_MAX_Y,
    "width": S_WIDTH,
    "height": S_HEIGHT,
    "bad_pixel_word": S_BAD_PIX_WORD,
}

#: How trigger ``kind`` codes are built from a RAW EXT_TRIGGER word.
TRIGGER_KIND_DOC = "2 * channel id + edge (1 rising, 0 falling)"


def new_state(width: int = 1 << 16, height: int = 1 << 16) -> np.ndarray:
    """A fresh decoder state for a sensor of ``width`` x ``height``: no time base yet, no bad event seen."""
    s = np.zeros(STATE_SIZE, dtype=np.int64)
    s[0] = -1  # time high not yet seen (both encodings keep it in slot 0)
    s[S_LAST_T] = np.iinfo(np.int64).min
    s[S_BAD_WORD] = -1
    s[S_BAD_PIX_WORD] = -1
    s[S_MAX_X] = -1
    s[S_MAX_Y] = -1
    s[S_WIDTH] = width
    s[S_HEIGHT] = height
    return s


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

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        hdr = parse_header(head)
        if hdr is None or not hdr.lines:
            return False
        version = hdr.evt_version()
        if version is not None:
            return version == cls.evt_version
        # A RAW header that names no encoding: the EVT 2.0 reader claims it so
        # that opening it reports the missing line instead of "unknown format".
        return cls.evt_version == "2.0" and not hdr.is_dat() and _looks_like_raw(hdr, path)

    def __init__(self, path, *, repair: bool = False):
        super().__init__(path, repair=repair)
        hdr = read_header(self.path, kind="RAW")
        self.header: PropheseeHeader = hdr
        version = hdr.evt_version()
        name = f"EVT {self.evt_version}"
        if version is None:
            raise self.error(
                f"RAW header has no '% evt {self.evt_version}' or '% format EVT{self.evt_version[0]}' line, "
                "so the encoding (EVT 2.0 / 3.0) is unknown; add the line or pass the format explicitly",
                offset=0,
            )
        if version != self.evt_version:
            other = {"2.0": "evt2", "3.0": "evt3", "2.1": "evt2.1 (not supported)"}.get(version, version)
            raise self.error(f"header says EVT {version}, not {name}: open it as {other}", offset=0)
        self.data_offset = hdr.length
        self.file_bytes = self.path.stat().st_size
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

    # streaming ---------------------------------------------------------------------
    def _blocks(self, state: np.ndarray, capacity: int) -> Iterator[tuple[int, tuple, int, int]]:
        """Decode the file block by block; yield ``(byte_offset, columns, n_events, n_triggers)``."""
        wb = self.word_bytes
        buf = np.empty(min(BLOCK_WORDS, max(self.n_words, 1)) * wb, dtype=np.uint8)
        kernel = type(self).kernel
        try:
            f = open(self.path, "rb")
        except OSError as e:
            raise self.error(f"cannot open: {e.strerror}") from None
        with f:
            f.seek(self.data_offset)
            word0 = 0
            while word0 < self.n_words:
                want = min(BLOCK_WORDS, self.n_words - word0)
                got = f.readinto(memoryview(buf)[: want * wb])
                if got < want * wb:
                    raise self.error("file shrank while reading", offset=self.data_offset + word0 * wb + got)
                words = buf[: want * wb].view(self.word_dtype)
                state[S_WORD0] = word0
                pos = 0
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
                    n, nt, nxt = kernel(words, pos, state, *cols)
                    yield self.data_offset + (word0 + pos) * wb, cols, int(n), int(nt)
                    pos = int(nxt)
                word0 += want

    def _chunks(self) -> Iterator[RecordingChunk]:
        w, h = self.info.width, self.info.height
        state = new_state(w, h)
        for offset, cols, n, nt in self._blocks(state, CHUNK_EVENTS):
            # The kernel checked time order and pixel bounds; a chunk without a
            # flagged event needs no second validation pass (see chunks()).
            clean = state[S_BAD_WORD] < 0 and state[S_BAD_PIX_WORD] < 0
            if not clean:
                if not self.repair:
                    self._raise_flagged(state)
                state[S_BAD_WORD] = -1
                state[S_BAD_PIX_WORD] = -1
            if n == 0 and nt == 0:
                continue
            t, x, y, p, tt, tk = cols
            ev = Events(t[:n], x[:n], y[:n], p[:n], w, h)
            trig = Triggers(tt[:nt].copy(), tk[:nt].copy()) if nt else None
            yield RecordingChunk(events=ev, triggers=trig, extra={"byte_offset": offset, "_checked": clean})
        self.stats = {k: int(state[STATE_SLOTS[k]]) for k in ("skipped_before_time", "ignored_words", "non_cd_events")}

    def chunks(self) -> Iterator[RecordingChunk]:
        """Stream the recording as checked chunks.

        Same contract as :meth:`Reader.chunks`; chunks the decoding kernel
        already found clean skip the second validation pass.
        """
        t_prev = np.iinfo(np.int64).min
        for chunk in self._chunks():
            ev = chunk.events
            checked = chunk.extra.pop("_checked", False)
            if len(ev):
                if not (checked and ev.t[0] >= t_prev):
                    prob = ev.first_problem(t_prev)
                    if prob is not None:
                        if not self.repair:
                            self._raise_at(chunk, *prob)
                        keep = ev.valid_mask(t_prev)
                        self._count_dropped(ev, keep, t_prev)
                        ev = ev[keep]
                        chunk.events = ev
                if len(ev):
                    t_prev = int(ev.t[-1])
            yield chunk

    def _raise_flagged(self, state: np.ndarray) -> None:
        """Raise at the first word the kernel flagged: time going backwards or a pixel outside the sensor."""
        tw, pw = int(state[S_BAD_WORD]), int(state[S_BAD_PIX_WORD])
        if tw >= 0 and (pw < 0 or tw <= pw):
            raise self.error(
                f"timestamp goes backwards (event at t={int(state[S_BAD_T])} us after a later one); "
                "use --repair to drop such events",
                offset=self.data_offset + tw * self.word_bytes,
            )
        raise self.error(
            f"pixel outside the sensor (x={int(state[S_BAD_PIX_X])}, y={int(state[S_BAD_PIX_Y])}, "
            f"sensor {self.info.width}x{self.info.height}); use --repair to drop such events",
            offset=self.data_offset + pw * self.word_bytes,
        )

    def _scan_sensor_size(self) -> tuple[int, int]:
        """Decode the whole file once (bounded memory) for the largest x and y."""
        state = new_state()
        for _, cols, n, _nt in self._blocks(state, CHUNK_EVENTS):
            state[S_MAX_X] = column_max(cols[1], 0, n, state[S_MAX_X])
            state[S_MAX_Y] = column_max(cols[2], 0, n, state[S_MAX_Y])
        return int(state[S_MAX_X]) + 1, int(state[S_MAX_Y]) + 1


def _looks_like_raw(hdr: PropheseeHeader, path: Path) -> bool:
    keys = {k.lower() for k in hdr.fields}
    return bool(keys & {"plugin_name", "system_id", "serial_number", "integrator_name", "geometry"}) or (
        path.suffix.lower() == ".raw"
    )

