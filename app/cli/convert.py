"""``evsort convert IN OUT``: any readable format to any writable one, streamed.

Chunks go from the reader to the writer one at a time, so memory stays bounded
whatever the recording's length. Frames, IMU samples and triggers are carried
when the output format stores them (and counted as not carried otherwise).

When the input turns out to be corrupt midway, the writer is still closed
properly: the output holds, readable, everything before the bad spot. The error
line is printed and the exit code is 2.
"""

from __future__ import annotations

import os
import sys
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
import typer

from evsort.inspection.errors import ConfigError, EvsortError, FormatError
from evsort.inspection.events import RecordingChunk
from evsort.inspection.io import open_writer

from ._reading import (
    guarded,
    open_reader,
    print_error,
    progress_enabled,
    reading_progress,
)

_SIDE_STREAMS = ("frames", "imu", "triggers")


@dataclass
class ConvertReport:
    """What a conversion did."""

    source: str
    target: str
    source_format: str
    target_format: str
    events: int = 0
    carried: dict[str, int] = field(default_factory=lambda: {k: 0 for k in _SIDE_STREAMS})
    not_carried: dict[str, int] = field(default_factory=lambda: {k: 0 for k in _SIDE_STREAMS})
    repaired: dict[str, int] = field(default_factory=dict)
    error: str | None = None


def time_window(chunks: Iterator[RecordingChunk], from_us: int | None, to_us: int | None) -> Iterator[RecordingChunk]:
    """Keep what lies in ``[first event + from_us, first event + to_us)``.

    Times are relative to the recording's first event. Side-stream items that
    come before the first event is known wait (they are few: frames/IMU only) and
    are cut with the same window. Reading stops once the events pass the end.
    """
    if from_us is None and to_us is None:
        yield from chunks
        return
    origin = None
    waiting: list[RecordingChunk] = []
    for chunk in chunks:
        if origin is None:
            if not len(chunk.events):
                waiting.append(chunk)
                continue
            origin = int(chunk.events.t[0])
            lo = origin + (from_us or 0)
            hi = None if to_us is None else origin + to_us
            for w in waiting:
                yield _cut(w, lo, hi)
            waiting = []
        yield _cut(chunk, lo, hi)
        ev = chunk.events
        if hi is not None and len(ev) and int(ev.t[-1]) >= hi:
            return
    # a recording without events: nothing defines the window's origin
    for w in waiting:
        yield RecordingChunk(w.events, extra=w.extra)


def _cut(chunk: RecordingChunk, lo: int, hi: int | None) -> RecordingChunk:
    from evsort.inspection.packets import _slice

    def part(stream):
        if stream is None or not len(stream):
            return stream
        a = int(np.searchsorted(stream.t, lo, "left"))
        b = len(stream) if hi is None else int(np.searchsorted(stream.t, hi, "left"))
        return _slice(stream, a, max(a, b))

    return RecordingChunk(
        chunk.events.time_slice(lo, hi),
        part(chunk.frames),
        part(chunk.imu),
        part(chunk.triggers),
        dict(chunk.extra),
    )


def _same_file(a: Path, b: Path) -> bool:
    try:
        return b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def convert_file(
    src: Path,
    dst: Path,
    *,
    out_format: str | None = None,
    in_format: str | None = None,
    repair: bool = False,
    from_s: float | None = None,
    to_s: float | None = None,
    show_progress: bool = False,
) -> ConvertReport:
    """Stream ``src`` into ``dst``; return what was written.

    Raises
    ------
    EvsortError
        Bad arguments, an unreadable input or an unwritable output. An input
        error midway raises after the output has been closed; the exception's
        ``report`` attribute holds the partial :class:`ConvertReport`.
    """
    if _same_file(src, dst) or src.resolve() == dst.resolve():
        raise ConfigError(f"{dst}: is the input file; refusing to overwrite it, give another output path")
    for name, v in (("--from-s", from_s), ("--to-s", to_s)):
        if v is not None and (not np.isfinite(v) or v < 0):
            raise ConfigError(f"{name} must be a number of seconds ≥ 0, got {v}")
    if from_s is not None and to_s is not None and to_s <= from_s:
        raise ConfigError(f"--to-s ({to_s}) must be after --from-s ({from_s})")
    from_us = None if from_s is None else int(round(from_s * 1e6))
    to_us = None if to_s is None else int(round(to_s * 1e6))

    with ExitStack() as stack:
        reader = stack.enter_context(open_reader(src, in_format, repair))
        try:
            writer = open_writer(dst, reader.width, reader.height, out_format, metadata=dict(reader.info.metadata))
        except OSError as e:
            raise FormatError(dst, f"cannot create: {e.strerror or e}") from None
        report = ConvertReport(str(src), str(dst), reader.info.format or reader.format, writer.format)
        keep = set(writer.streams)
        try:
            with writer, reading_progress(src, reader, f"{src.name} → {dst.name}", show_progress) as bar:
                for chunk in time_window(guarded(src, reader.chunks()), from_us, to_us):
                    out = RecordingChunk(chunk.events, extra=chunk.extra)
                    for k in _SIDE_STREAMS:
                        s = getattr(chunk, k)
                        if s is None or not len(s):
                            continue
                        if k in keep:
                            setattr(out, k, s)
                            report.carried[k] += len(s)
                        else:
                            report.not_carried[k] += len(s)
                    try:
                        writer.write(out)
                    except OSError as e:
                        raise FormatError(dst, f"write failed: {e.strerror or e}") from None
                    report.events += len(out.events)
                    bar.update(chunk, report.events)
        except EvsortError as e:
            report.repaired = dict(reader.repaired)
            report.error = str(e)
            e.report = report
            raise
        except OSError as e:
            # the writer's close (leaving the with block) can fail too
            raise FormatError(dst, f"write failed: {e.strerror or e}") from None
        report.repaired = dict(reader.repaired)
        return report


def summary_lines(r: ConvertReport) -> list[str]:
    """The human summary, one fact per line."""
    lines = [f"{r.source} ({r.source_format}) → {r.target} ({r.target_format}): {r.events:,} events written"]
    carried = ", ".join(f"{k} {v:,}" for k, v in r.carried.items() if v)
    if carried:
        lines.append(f"carried: {carried}")
    lost = ", ".join(f"{k} {v:,}" for k, v in r.not_carried.items() if v)
    if lost:
        lines.append(f"not carried (the {r.target_format} writer does not store them): {lost}")
    if r.repaired:
        total = sum(r.repaired.values())
        why = ", ".join(f"{v:,} {k}" for k, v in r.repaired.items())
        lines.append(f"dropped by --repair: {total:,} events ({why})")
    if r.error is not None:
        lines.append(f"stopped at an input error; {r.target} holds the {r.events:,} events before it")
    return lines


def convert(
    src: Path = typer.Argument(..., metavar="IN", help="Recording to read.", show_default=False),
    dst: Path = typer.Argument(
        ...,
        metavar="OUT",
        help="File to write; its extension picks the format unless --format is given.",
        show_default=False,
    ),
    format: str = typer.Option(None, "--format", "-f", help="Output format name; default: chosen by OUT's extension."),
    input_format: str = typer.Option(None, "--input-format", help="Read IN as this format instead of detecting it."),
    repair: bool = typer.Option(
        False, "--repair", help="Drop events that break the rules instead of stopping, and report how many."
    ),
    from_s: float = typer.Option(None, "--from-s", help="Start, in seconds after the first event."),
    to_s: float = typer.Option(None, "--to-s", help="End (exclusive), in seconds after the first event."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar and no summary."),
):
    """Convert a recording to another format, streamed chunk by chunk."""
    try:
        report = convert_file(
            src,
            dst,
            out_format=format,
            in_format=input_format,
            repair=repair,
            from_s=from_s,
            to_s=to_s,
            show_progress=progress_enabled(quiet),
        )
    except EvsortError as e:
        partial = getattr(e, "report", None)
        if partial is not None and not quiet:
            for line in summary_lines(partial):
                print(line)
            sys.stdout.flush()
        print_error(src, e)
        raise typer.Exit(2)
    if not quiet:
        for line in summary_lines(report):
            print(line)


def register(app: typer.Typer) -> None:
    app.command("convert")(convert)
