"""``evsort info FILE...``: what a recording holds.

Each file is streamed once through :class:`~evsort.inspection.recording_stats.RecordingStats`
(bounded memory, whatever its length). A bad file prints its error line and the
others are still reported; the exit code is then 2.

A clean AEDAT4 file up to :data:`PLAIN_MAX_BYTES` is described without numba
(:mod:`evsort.inspection.aedat4_summary`: the same output, measured in
``docs/benchmarks.md``); numba starts only when a file needs the compiled readers.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from evsort.inspection.errors import EvsortError
from evsort.inspection.stats_summary import DEFAULT_BINS_US, StatsSummary

#: Files up to this size go the numba-free way. numpy costs ~70 ns/event there against ~22 for the compiled
#: readers, but those first pay ~1.2 CPU s to start numba and load their kernels (an 8.2 M-event, 61 MB file: 0.57
#: vs 0.18 CPU s once started; 2-core AMD EPYC, loaded): numpy is ahead up to ~25 M events. Larger files keep the
#: compiled readers and their progress bar (the numba-free way has none).
PLAIN_MAX_BYTES = 64 << 20


def plain_description(path: Path, *, format: str | None = None, repair: bool = False) -> dict | None:
    """:func:`inspect_file`'s answer for a clean AEDAT4 file, without numba; None for every other file."""
    if repair or format not in (None, "aedat4"):
        return None
    try:
        if path.stat().st_size > PLAIN_MAX_BYTES:
            return None
        from evsort.inspection.aedat4_summary import summarize

        s = summarize(path)
    except OSError:
        return None  # the compiled way reports it
    return None if s is None else describe(path, s, s.stats)


def inspect_file(path: Path, *, format: str | None = None, repair: bool = False, show_progress: bool = False) -> dict:
    """Stream ``path`` and return its description (the ``--json`` object).

    Raises
    ------
    EvsortError
        The file cannot be read (see :class:`~evsort.inspection.errors.FormatError`).
    """
    from evsort.inspection.recording_stats import RecordingStats

    from ._reading import guarded, open_reader, reading_progress

    with open_reader(path, format, repair) as reader:
        stats = RecordingStats(DEFAULT_BINS_US)
        with reading_progress(path, reader, f"reading {path.name}", show_progress) as bar:
            n = 0
            for chunk in guarded(path, reader.chunks()):
                stats.add(chunk)
                n += len(chunk.events)
                bar.update(chunk, n)
        return describe(path, reader, stats.summary())


def describe(path: Path, reader, s: StatsSummary) -> dict:
    """The JSON-ready description of a streamed recording."""
    info = reader.info
    return {
        "path": str(path),
        "format": info.format or reader.format,
        "width": int(reader.width),
        "height": int(reader.height),
        "events": s.events,
        "duration_us": s.duration_us,
        "t_start_us": s.t_start_us,
        "t_end_us": s.t_end_us,
        "on_events": s.on_events,
        "off_events": s.off_events,
        "on_fraction": s.on_fraction,
        "mean_rate_hz": s.mean_rate_hz,
        "peak_rate_hz": s.peak_rate_hz(min(DEFAULT_BINS_US)),
        "peak_rate_hz_by_bin_us": {str(b): s.peak_rate_hz(b) for b in DEFAULT_BINS_US},
        "streams": s.streams(),
        "declared_streams": list(info.streams),
        "header_event_count": info.event_count,
        "metadata": info.metadata,
        "repaired": dict(reader.repaired),
        "file_bytes": path.stat().st_size,
    }


def _json_default(o):
    # metadata can hold numpy scalars, bytes or paths; show them as plain values
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, bytes):
        return o.decode("utf-8", "replace")
    return str(o)


# human output ----------------------------------------------------------------------
def _rate(hz: float | None) -> str:
    if hz is None:
        return "—"
    for scale, unit in ((1e6, "Mev/s"), (1e3, "kev/s")):
        if hz >= scale:
            return f"{hz / scale:.3g} {unit}"
    return f"{hz:.3g} ev/s"


def _duration(us: int) -> str:
    if us >= 1_000_000:
        return f"{us / 1e6:.4g} s"
    if us >= 1_000:
        return f"{us / 1e3:.4g} ms"
    return f"{us} µs"


def rows(d: dict) -> list[tuple[str, str]]:
    """The (name, value) lines of one file's description, as the panel shows them."""
    out = [("format", d["format"]), ("sensor", f"{d['width']} × {d['height']}"), ("events", f"{d['events']:,}")]
    if d["events"]:
        out.append(("time", f"{d['t_start_us']:,} … {d['t_end_us']:,} µs"))
    out.append(("duration", _duration(d["duration_us"])))
    if d["on_fraction"] is not None:
        out.append(("ON / OFF", f"{d['on_events']:,} / {d['off_events']:,}  ({100 * d['on_fraction']:.1f} % ON)"))
    out.append(("mean rate", _rate(d["mean_rate_hz"])))
    peaks = ", ".join(f"{_rate(v)} over {_duration(int(b))}" for b, v in d["peak_rate_hz_by_bin_us"].items())
    out.append(("peak rate", peaks if d["events"] else "—"))
    others = {k: v for k, v in d["streams"].items() if k != "events" and (v or k in d["declared_streams"])}
    out.append(("other streams", ", ".join(f"{k} {v:,}" for k, v in others.items()) or "none"))
    if d["repaired"]:
        out.append(("repaired", ", ".join(f"{v:,} dropped: {k}" for k, v in d["repaired"].items())))
    for k, v in d["metadata"].items():
        text = v if isinstance(v, str) else json.dumps(v, default=_json_default)
        lines = text.strip().splitlines() or [""]
        if len(lines) > 1:
            text = f"{lines[0]} … ({len(lines)} lines; all in --json)"
        if len(text) > 100:
            text = text[:97] + "..."
        out.append((str(k), text))
    return out


def _cells(text: str) -> int:
    """Terminal cells ``text`` takes (East Asian wide characters take two)."""
    if text.isascii():
        return len(text)
    import unicodedata

    return sum(2 if unicodedata.east_asian_width(c) in "WF" else 1 for c in text)


def _fit(text: str, cells: int) -> str:
    """``text`` cut to ``cells`` terminal cells, ending in "…" when cut."""
    if _cells(text) <= cells:
        return text
    while text and _cells(text) > cells - 1:
        text = text[:-1]
    return text + "…"


def render(d: dict, *, color: bool = False, columns: int = 120) -> str:
    """One file's description as a boxed table at most ``columns`` wide (names right-aligned, bold cyan with
    ``color``); values too long for it end in "…" (``--json`` has them whole).

    Drawn by hand rather than with rich: importing and laying out rich's panel cost
    ~0.1 s of the ~0.6 s an ``evsort info`` takes on a demo recording.
    """
    lines = rows(d)
    name_w = max(_cells(k) for k, _ in lines)
    room = max(columns - 4 - name_w - 2, 20)
    lines = [(k, _fit(v, room)) for k, v in lines]
    body = [" " * (name_w - _cells(k)) + k + "  " + v for k, v in lines]
    title = f" {d['path']} "
    width = max(max(_cells(b) for b in body), _cells(title) + 1)
    bold, cyan, off = ("\x1b[1m", "\x1b[1;36m", "\x1b[0m") if color else ("", "", "")
    out = ["╭─" + bold + title + off + "─" * (width + 1 - _cells(title)) + "╮"]
    for (k, v), b in zip(lines, body):
        pad = " " * (width - _cells(b))
        out.append("│ " + " " * (name_w - _cells(k)) + cyan + k + off + "  " + v + pad + " │")
    out.append("╰" + "─" * (width + 2) + "╯")
    return "\n".join(out)


def _color(stream) -> bool:
    """Colour as rich would decide it: a terminal, and neither NO_COLOR nor TERM=dumb."""
    import os

    if os.environ.get("NO_COLOR") or os.environ.get("TERM") == "dumb":
        return False
    if os.environ.get("FORCE_COLOR"):
        return True
    return hasattr(stream, "isatty") and stream.isatty()


def info(
    files: list[Path] = typer.Argument(..., help="Recordings to describe.", show_default=False),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object per file, one per line."),
    repair: bool = typer.Option(
        False,
        "--repair",
        help="Drop events that break the rules (time going back, pixel outside the sensor) and count them.",
    ),
    format: str = typer.Option(None, "--format", "-f", help="Read as this format instead of detecting it."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
):
    """Format, sensor size, duration, event count, ON/OFF balance, event rates, other streams and metadata of each
    file."""
    from ._reading import print_error, progress_enabled

    failed = 0
    show = progress_enabled(quiet)
    for path in files:
        try:
            d = plain_description(path, format=format, repair=repair)
            if d is None:
                from evsort.inspection.numba_start import quick_start

                quick_start()  # before the readers' kernels load (this command owns its process)
                d = inspect_file(path, format=format, repair=repair, show_progress=show)
        except (EvsortError, OSError) as e:
            print_error(path, e)
            failed += 1
            continue
        if as_json:
            sys.stdout.write(json.dumps(d, default=_json_default) + "\n")
            sys.stdout.flush()
        else:
            import shutil

            columns = shutil.get_terminal_size((80, 24)).columns
            sys.stdout.write(render(d, color=_color(sys.stdout), columns=columns) + "\n")
            sys.stdout.flush()
    if failed:
        raise typer.Exit(2)


def register(app: typer.Typer) -> None:
    app.command("info")(info)
