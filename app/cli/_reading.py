"""What ``evsort info`` and ``evsort convert`` share: opening a recording, the error
line, and a progress bar that follows a reader through its file.
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

from evsort.inspection.errors import ConfigError, FormatError

if TYPE_CHECKING:  # the readers import numba; `evsort info` on a clean AEDAT4 file never loads them
    from evsort.inspection.events import RecordingChunk
    from evsort.inspection.io.base import Reader


def error_line(path, err: BaseException) -> str:
    """One line naming the file: ``PATH: byte N: reason`` (the text after ``evsort: error:``)."""
    if (isinstance(err, FormatError) and err.path) or isinstance(err, ConfigError):
        return str(err)
    if isinstance(err, OSError):
        return f"{os.fspath(path)}: {err.strerror or err}"
    msg = str(err)
    p = os.fspath(path)
    return msg if msg.startswith(p) else f"{p}: {msg}"


def open_reader(path, format: str | None, repair: bool) -> Reader:
    """Open ``path`` for streaming; OS errors become :class:`FormatError`."""
    from evsort.inspection.io import open_recording

    try:
        return open_recording(path, format, repair=repair)
    except OSError as e:
        raise FormatError(path, f"cannot open: {e.strerror or e}") from None


def guarded(path, chunks: Iterator[RecordingChunk]) -> Iterator[RecordingChunk]:
    """Pass ``chunks`` on, turning an OS error while reading into a :class:`FormatError`."""
    try:
        yield from chunks
    except OSError as e:
        raise FormatError(path, f"read failed: {e.strerror or e}") from None


def print_error(path, err: BaseException) -> None:
    print(f"evsort: error: {error_line(path, err)}", file=sys.stderr, flush=True)


class _NoProgress:
    def update(self, chunk: RecordingChunk, events_so_far: int) -> None:
        pass


class _ChunkProgress:
    """Advance a rich task by the bytes a reader has consumed, or by events.

    Readers tell where a chunk's data starts (``extra["byte_offset"]``); the bar
    follows that offset when there is one and the file size is known, otherwise
    the events read against the header's event count (or just counts them).
    """

    def __init__(self, progress, task, size: int, event_total: int | None):
        self.progress = progress
        self.task = task
        self.size = size
        self.event_total = event_total
        self.by_bytes = None

    def update(self, chunk: RecordingChunk, events_so_far: int) -> None:
        off = chunk.extra.get("byte_offset") if chunk.extra else None
        if self.by_bytes is None:
            self.by_bytes = off is not None and self.size > 0
            total = self.size if self.by_bytes else self.event_total
            self.progress.update(self.task, total=total)
        if self.by_bytes and off is not None:
            self.progress.update(self.task, completed=min(int(off), self.size), events=events_so_far)
        elif not self.by_bytes:
            self.progress.update(self.task, completed=events_so_far, events=events_so_far)


def progress_enabled(quiet: bool) -> bool:
    """A bar only for a person watching: stderr is a terminal and no ``--quiet``."""
    return not quiet and sys.stderr.isatty() and not os.environ.get("EVSORT_NO_PROGRESS")


@contextmanager
def reading_progress(path: Path, reader: Reader, label: str, enabled: bool):
    """Yield an object whose ``update(chunk, events_so_far)`` moves a bar on stderr."""
    if not enabled:
        yield _NoProgress()
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    try:
        size = os.stat(path).st_size
    except OSError:
        size = 0
    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>5.1f}%"),
        TextColumn("{task.fields[events]:,} events"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,
    )
    with progress:
        task = progress.add_task(label, total=None, events=0)
        bar = _ChunkProgress(progress, task, size, reader.info.event_count)
        try:
            yield bar
        finally:
            progress.update(task, completed=progress.tasks[0].total or 0)


__all__ = ["error_line", "guarded", "open_reader", "print_error", "progress_enabled", "reading_progress"]
