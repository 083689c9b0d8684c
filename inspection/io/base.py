"""Reader and writer protocols, the format registry and format detection.

A reader streams a recording as :class:`~evsort.inspection.events.RecordingChunk`
objects of bounded size (never the whole file). The base class checks every
chunk against the event model (time non-decreasing across chunks, pixels inside
the sensor, polarity ±1) and either raises a :class:`FormatError` naming the file
and offset, or — with ``repair=True`` — drops the bad events and counts them in
:attr:`Reader.repaired`.
"""

from __future__ import annotations

import os
import stat
import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Iterator

import numpy as np

from ..errors import FormatError
from ..events import Events, RecordingChunk

#: Upper bound on events per chunk a reader should yield (bounded memory).
MAX_CHUNK_EVENTS = 1 << 20
#: Bytes a reader reads to sniff the format.
SNIFF_BYTES = 1 << 16
_T_MIN = int(np.iinfo(np.int64).min)
_PATH_TYPE = type(Path())  # PosixPath or WindowsPath: a path given as one is not parsed again


@dataclass
class StreamInfo:
    """What a reader knows about a recording before streaming it.

    ``streams`` names what the file carries: ``"events"``, ``"frames"``, ``"imu"``,
    ``"triggers"``. ``event_count`` and ``duration_us`` are filled when the header
    tells them cheaply, else None.
    """

    path: str
    format: str
    width: int
    height: int
    streams: list[str] = field(default_factory=lambda: ["events"])
    metadata: dict = field(default_factory=dict)
    event_count: int | None = None
    duration_us: int | None = None


class Reader(ABC):
    """Base of every recording reader.

    Subclasses set :attr:`format`, :attr:`extensions`, :attr:`description`,
    implement :meth:`sniff` (magic bytes; return False for formats that have
    none), fill ``self.info`` in ``__init__`` and implement :meth:`_chunks`.

    A chunk's ``extra`` may hold ``"byte_offset"`` (where its data starts in the
    file), ``"bytes_per_event"`` (fixed-size formats) or ``"line"`` (text formats,
    line of its first event) so errors can point at the exact place. A reader whose
    decoder already checked the events within the chunk sets
    ``extra["validated"] = True``; the check is then not repeated (continuity with
    the previous chunk is still checked here).
    """

    format: ClassVar[str] = ""
    extensions: ClassVar[tuple[str, ...]] = ()
    description: ClassVar[str] = ""
    #: True when the format has magic bytes / a header that :meth:`sniff` checks.
    has_magic: ClassVar[bool] = True

    def __init__(self, path, *, repair: bool = False):
        self.path = path if type(path) is _PATH_TYPE else Path(path)
        self.repair = repair
        self.repaired: dict[str, int] = {}
        self.info: StreamInfo
        seen = _take_sniffed(self.path)
        #: the file's first bytes as format detection read them (``SNIFF_BYTES``, or the
        #: whole file when shorter), or None when the reader was not opened by detection
        self.sniffed_head: bytes | None = None if seen is None else seen.head
        if seen is not None:
            st = seen.stat
        else:
            try:
                st = os.stat(self.path)
            except FileNotFoundError:
                raise FormatError(self.path, "no such file") from None
            except OSError as e:
                raise FormatError(self.path, f"cannot read: {e.strerror or e}") from None
        if stat.S_ISDIR(st.st_mode):
            raise FormatError(self.path, "is a directory, not a recording")
        #: the file's status when it was opened (one system call serves the reader)
        self.file_stat = st

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        """Whether ``head`` (the file's first bytes) identifies this format."""
        return False

    @abstractmethod
    def _chunks(self) -> Iterator[RecordingChunk]:
        """Yield the file's content in order, in chunks of at most ~MAX_CHUNK_EVENTS events."""

    # public API ---------------------------------------------------------------
    @property
    def width(self) -> int:
        return self.info.width

    @property
    def height(self) -> int:
        return self.info.height

    def chunks(self) -> Iterator[RecordingChunk]:
        """Stream the recording as checked chunks."""
        t_prev = _T_MIN
        for chunk in self._chunks():
            ev = chunk.events
            checked = chunk.extra.pop("validated", False)
            if len(ev) and checked and not self.repair and ev.t[0] >= t_prev:
                t_prev = int(ev.t[-1])
            elif len(ev):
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

    def events(self, *, every_us: int | None = None, every_n: int | None = None) -> Iterator[Events]:
        """Stream events only, re-cut into packets of ``every_us`` µs or ``every_n`` events when given."""
        if every_us is None and every_n is None:
            for c in self.chunks():
                if len(c.events):
                    yield c.events
            return
        from ..packets import packetize

        for pkt in packetize(self.chunks(), span_us=every_us, count=every_n, emit_empty=False):
            yield pkt.events

    def read_all(self) -> RecordingChunk:
        """The whole recording in memory: for small files and tests only."""
        from ..events import Frames, Imu, Triggers

        parts = list(self.chunks())
        return RecordingChunk(
            events=Events.concatenate([c.events for c in parts], self.width, self.height),
            frames=Frames.concatenate(c.frames for c in parts),
            imu=Imu.concatenate(c.imu for c in parts),
            triggers=Triggers.concatenate(c.triggers for c in parts),
        )

    # seeking (see :mod:`evsort.inspection.seek_index`) ---------------------------------
    def packet_index(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Seek points from a table in the file: ``(first event time, resume token)`` int64 arrays, or None.

        Reading a token back with :meth:`resume_at` restarts the stream there, and
        every event at or after the point's time comes at or after the token.
        Formats without such a table return None (the default).
        """
        return None

    def resume_points(self, chunk: RecordingChunk) -> tuple[np.ndarray, np.ndarray] | None:
        """Seek points found while reading ``chunk`` (same meaning as :meth:`packet_index`), or None.

        Readers that find them while decoding put them in ``chunk.extra["resume_points"]``
        (taken before any repair drops events, so rows and offsets are the file's own).
        """
        return chunk.extra.get("resume_points")

    def resume_at(self, token: int) -> None:
        """Make the next :meth:`chunks` start at a token from :meth:`packet_index` or :meth:`resume_points`."""
        raise self.error("this format cannot resume in the middle (no seek points)")

    def close(self) -> None:
        """Release the file; readers holding handles override this."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # helpers for subclasses ------------------------------------------------------
    def error(self, reason: str, *, offset: int | None = None, line: int | None = None) -> FormatError:
        return FormatError(self.path, reason, offset=offset, line=line)

    def _raise_at(self, chunk: RecordingChunk, reason: str, index: int):
        ex = chunk.extra
        ev = chunk.events
        detail = (
            f"{reason} (t={int(ev.t[index])} us, x={int(ev.x[index])}, y={int(ev.y[index])}, "
            f"sensor {ev.width}x{ev.height}); use --repair to drop such events"
        )
        if "line" in ex and ex.get("line_per_event", True):
            raise self.error(detail, line=int(ex["line"]) + index)
        if "byte_offset" in ex:
            bpe = ex.get("bytes_per_event")
            off = int(ex["byte_offset"]) + (index * int(bpe) if bpe else 0)
            if not bpe:
                detail = f"event {index} of the block: " + detail
            raise self.error(detail, offset=off)
        raise self.error(detail)

    def _count_dropped(self, ev: Events, keep: np.ndarray, t_prev: int) -> None:
        bad = ~keep
        outside = int(np.count_nonzero(bad & ((ev.x >= ev.width) | (ev.y >= ev.height))))
        badp = int(np.count_nonzero(bad & (ev.p != 1) & (ev.p != -1)))
        back = int(np.count_nonzero(bad)) - outside - badp
        for k, v in (("pixel outside the sensor", outside), ("bad polarity", badp), ("timestamp goes backwards", back)):
            if v > 0:
                self.repaired[k] = self.repaired.get(k, 0) + v


class Writer(ABC):
    """Base of every recording writer.

    Writers are context managers; leaving the ``with`` block — also through an
    exception — closes the file in a readable state, so nothing written before
    an input error is lost.
    """

    format: ClassVar[str] = ""
    extensions: ClassVar[tuple[str, ...]] = ()
    description: ClassVar[str] = ""
    #: streams this writer can store besides events
    streams: ClassVar[tuple[str, ...]] = ("events",)

    def __init__(self, path, width: int, height: int, *, metadata: dict | None = None):
        self.path = Path(path)
        self.width = int(width)
        self.height = int(height)
        self.metadata = dict(metadata or {})
        if self.path.is_dir():
            raise FormatError(self.path, "is a directory; give an output file name")
        parent = self.path.parent
        if not parent.exists():
            raise FormatError(self.path, f"output folder {parent} does not exist")

    @abstractmethod
    def write(self, chunk: RecordingChunk | Events) -> None:
        """Append events (and the chunk's other streams where the format stores them)."""

    @abstractmethod
    def close(self) -> None:
        """Finish the file; safe to call twice."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


# registry -----------------------------------------------------------------------
READERS: dict[str, type[Reader]] = {}
WRITERS: dict[str, type[Writer]] = {}


def register_reader(cls: type[Reader]) -> type[Reader]:
    READERS[cls.format] = cls
    return cls


def register_writer(cls: type[Writer]) -> type[Writer]:
    WRITERS[cls.format] = cls
    return cls


def _suffix(path: Path) -> str:
    name = path.name.lower()
    for ext in sorted({e for c in [*READERS.values(), *WRITERS.values()] for e in c.extensions}, key=len, reverse=True):
        if name.endswith(ext):
            return ext
    return path.suffix.lower()


@dataclass(frozen=True)
class _Sniffed:
    """What format detection read of a file, handed to the reader that open_recording makes next."""

    path: Path
    stat: os.stat_result
    head: bytes


_handoff = threading.local()


def _take_sniffed(path: Path) -> _Sniffed | None:
    """The detection result waiting for a reader of ``path`` in this thread (taken once), or None."""
    seen = getattr(_handoff, "seen", None)
    if seen is None or seen.path != path:
        return None
    _handoff.seen = None
    return seen


def detect_format(path) -> str:
    """Name of the reader for ``path``: by magic bytes first, then by extension for formats without magic."""
    return _detect(Path(path))[0]


def _detect(path: Path) -> tuple[str, _Sniffed]:
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError, ValueError):
        raise FormatError(path, "no such file") from None
    except OSError as e:
        raise FormatError(path, f"cannot open: {e.strerror}") from None
    if stat.S_ISDIR(st.st_mode):
        raise FormatError(path, "is a directory, not a recording")
    try:
        with open(path, "rb") as f:
            head = f.read(SNIFF_BYTES)
    except OSError as e:
        raise FormatError(path, f"cannot open: {e.strerror}") from None
    if not head:
        raise FormatError(path, "file is empty", offset=0)
    seen = _Sniffed(path, st, head)
    for name, cls in READERS.items():
        if cls.has_magic and cls.sniff(head, path):
            return name, seen
    ext = _suffix(path)
    for name, cls in READERS.items():
        if not cls.has_magic and ext in cls.extensions:
            return name, seen
    if head.startswith(b"\x89HDF\r\n\x1a\n"):
        raise FormatError(path, _hdf5_kind(path), offset=0)
    for name, cls in READERS.items():
        if cls.has_magic and ext in cls.extensions:
            raise FormatError(path, f"extension says {name} but the header does not match that format", offset=0)
    known = ", ".join(sorted(READERS))
    raise FormatError(path, f"unrecognised format (known: {known})", offset=0)


def _hdf5_kind(path) -> str:
    """Why an HDF5 file no reader claims is not a recording, in words a user can act on."""
    from . import hdf5_guard

    # through the guard: a damaged file must not crash this process (see hdf5_guard)
    layout = hdf5_guard.inspect(path, partial=True)
    if layout.root_attr_text("evsort_format") == "evsort.objects":
        return "a labelled object data set, not a recording; use `evsort dataset info`"
    if layout.error is not None:
        return f"HDF5 file that cannot be read: {layout.error}"
    top = sorted({name.split("/")[1] for name in [*layout.groups, *layout.datasets] if name != "/"})[:6]
    return f"HDF5 file without event data evsort knows (top-level groups: {', '.join(top) or 'none'})"


def open_recording(path, format: str | None = None, *, repair: bool = False) -> Reader:
    """Open a recording for streaming, detecting its format unless ``format`` is given."""
    from .. import io as _io  # noqa: F401  (registers built-in readers)

    path = path if type(path) is _PATH_TYPE else Path(path)
    if format is not None:
        name, seen = format, None
    else:
        name, seen = _detect(path)
    cls = READERS.get(name)
    if cls is None:
        raise FormatError(path, f"no reader for format {name!r} (known: {', '.join(sorted(READERS))})")
    # the reader may start from what detection read instead of reading it again
    _handoff.seen = seen
    try:
        return cls(path, repair=repair)
    finally:
        _handoff.seen = None


def open_writer(path, width: int, height: int, format: str | None = None, *, metadata: dict | None = None) -> Writer:
    """Open a writer chosen by ``format`` or by the output file's extension."""
    from .. import io as _io  # noqa: F401

    path = Path(path)
    if format is None:
        ext = _suffix(path)
        matches = [n for n, c in WRITERS.items() if ext in c.extensions]
        if not matches:
            known = ", ".join(f"{n} ({'/'.join(c.extensions)})" for n, c in sorted(WRITERS.items()))
            raise FormatError(path, f"cannot write files ending in {ext!r}; writable formats: {known}")
        format = matches[0]
    cls = WRITERS.get(format)
    if cls is None:
        raise FormatError(path, f"no writer for format {format!r} (known: {', '.join(sorted(WRITERS))})")
    return cls(path, width, height, metadata=metadata)


def file_size(path) -> int:
    return os.stat(path).st_size
