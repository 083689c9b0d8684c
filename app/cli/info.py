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


def render(d: dict):
    """A rich panel for one file's description."""
    from rich.panel import Panel
    from rich.table import Table

    g = Table.grid(padding=(0, 2))
    g.add_column(style="bold cyan", justify="right")
    g.add_column()
    g.add_row("format", d["format"])
    g.add_row("sensor", f"{d['width']} × {d['height']}")
    g.add_row("events", f"{d['events']:,}")
    if d["events"]:
        g.add_row("time", f"{d['t_start_us']:,} … {d['t_end_us']:,} µs")
    g.add_row("duration", _duration(d["duration_us"]))
    if d["on_fraction"] is not None:
        g.add_row("ON / OFF", f"{d['on_events']:,} / {d['off_events']:,}  ({100 * d['on_fraction']:.1f} % ON)")
    g.add_row("mean rate", _rate(d["mean_rate_hz"]))
    peaks = ", ".join(f"{_rate(v)} over {_duration(int(b))}" for b, v in d["peak_rate_hz_by_bin_us"].items())
    g.add_row("peak rate", peaks if d["events"] else "—")
    others = {k: v for k, v in d["streams"].items() if k != "events" and (v or k in d["declared_streams"])}
    g.add_row("other streams", ", ".join(f"{k} {v:,}" for k, v in others.items()) or "none")
    if d["repaired"]:
        g.add_row("repaired", ", ".join(f"{v:,} dropped: {k}" for k, v in d["repaired"].items()))
    for k, v in d["metadata"].items():
        text = v if isinstance(v, str) else json.dumps(v, default=_json_default)
        lines = text.strip().splitlines() or [""]
        if len(lines) > 1:
            text = f"{lines[0]} … ({len(lines)} lines; all in --json)"
        if len(text) > 100:
            text = text[:97] + "..."
        g.add_row(str(k), text)
    return Panel(g, title=f"[bold]{d['path']}", title_align="left", expand=False)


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

    console = None  # rich's console only for the panels (its import is ~0.05 s of a --json run)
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
            if console is None:
                from rich.console import Console

                console = Console()
            console.print(render(d))
    if failed:
        raise typer.Exit(2)


def register(app: typer.Typer) -> None:
    app.command("info")(info)
