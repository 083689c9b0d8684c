"""``evsort filter``, ``evsort plugins list|show`` and ``evsort config list|show``.

``evsort filter IN OUT --config NAME|PATH`` runs a pipeline's filter stages over a
recording and writes the filtered stream (format by OUT's extension). Stages
after the filters (tracker, classifier, ...) are not run; ``evsort track`` and
friends run those. The output is closed properly also when the input turns out
to be corrupt midway: it then holds, readable, everything filtered before.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional

import typer

from evsort.inspection.errors import ConfigError, EvsortError, FormatError

_SIDE_STREAMS = ("frames", "imu", "triggers")
#: StageKind's values, spelled out: importing evsort.inspection.stages imports pydantic (~0.25 s of a listing's
#: start). tests/app/cli/test_pipeline_cli.py checks they are StageKind's.
STAGE_KINDS = ("filter", "tracker", "object", "classifier", "sorter", "sink")
#: Filtered events are gathered up to this many before each write (few, large writes).
WRITE_BATCH_EVENTS = 1 << 18


@dataclass
class FilterReport:
    """What ``evsort filter`` did."""

    source: str
    target: str
    pipeline: str
    packets: int = 0
    events_in: int = 0
    events_out: int = 0
    skipped_stages: list[str] = field(default_factory=list)
    meters: list = field(default_factory=list)
    repaired: dict[str, int] = field(default_factory=dict)
    perf: bool = False
    wall_s: float = 0.0
    packet_span_us: int | None = None
    processing_ns: int = 0
    processing_ns_max: int = 0
    consumer_ns: int = 0
    error: str | None = None

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("source", "target", "pipeline", "packets", "events_in", "events_out",
                                           "skipped_stages", "repaired", "wall_s", "packet_span_us", "error")}
        if self.perf:
            d.update(
                processing_ns=self.processing_ns, processing_ns_max=self.processing_ns_max, writing_ns=self.consumer_ns
            )
        d["stages"] = [m.as_dict() for m in self.meters if not m.id.startswith("(") or self.perf]
        return d


class _ProgressSource:
    """A reader seen through a progress bar: what the runner streams from."""

    def __init__(self, path, reader, bar):
        self.path, self.reader, self.bar = path, reader, bar
        self.info = reader.info

    def chunks(self) -> Iterator:
        from ._reading import guarded

        n = 0
        for chunk in guarded(self.path, self.reader.chunks()):
            n += len(chunk.events)
            self.bar.update(chunk, n)
            yield chunk


def filter_pipeline(pipe):
    """The part of ``pipe`` that ``evsort filter`` runs: the enabled filters (and sinks) before any tracker.

    Returns ``(pipeline, skipped_ids)``.
    """
    from evsort.inspection.pipeline import Pipeline
    from evsort.inspection.stages import StageKind

    keep, skipped, past = [], [], False
    for s in pipe.steps:
        if s.kind not in (StageKind.FILTER, StageKind.SINK):
            past = True
        if past:
            if s.enabled:
                skipped.append(s.id)
        else:
            keep.append(s)
    return Pipeline(keep, pipe.settings.model_copy(), registry=pipe.registry, base_dir=pipe.base_dir), skipped


def filter_file(
    src: Path,
    dst: Path,
    config: str,
    overrides: list[str] = (),
    *,
    packet_us: int | None = None,
    packet_events: int | None = None,
    perf: bool = False,
    out_format: str | None = None,
    in_format: str | None = None,
    repair: bool = False,
    show_progress: bool = False,
) -> FilterReport:
    """Run the filter stages of pipeline ``config`` over ``src`` and write the result to ``dst``.

    Raises
    ------
    EvsortError
        Bad arguments or pipeline, an unreadable input, an unwritable output or a
        failing stage. Raised after the output is closed; the exception's
        ``report`` attribute holds the partial :class:`FilterReport`.
    """
    from contextlib import ExitStack

    from evsort.inspection.events import Events, RecordingChunk
    from evsort.inspection.io import open_writer
    from evsort.inspection.io.background import BackgroundWriter
    from evsort.inspection.pipeline import Pipeline
    from evsort.inspection.runner import Runner

    from ._reading import open_reader, reading_progress

    if packet_us is not None and packet_events is not None:
        raise ConfigError("give --packet-us or --packet-events, not both")
    from evsort.inspection.pipeline import MAX_PACKET_EVENTS, MAX_PACKET_US

    for name, v, top in (
        ("--packet-us", packet_us, MAX_PACKET_US),
        ("--packet-events", packet_events, MAX_PACKET_EVENTS),
    ):
        if v is not None and not 1 <= v <= top:
            raise ConfigError(f"{name} must be between 1 and {top:,}, got {v}")
    if src.resolve() == dst.resolve() or (dst.exists() and os.path.samefile(src, dst)):
        raise ConfigError(f"{dst}: is the input file; refusing to overwrite it, give another output path")
    full = Pipeline.load(config)
    full.apply_overrides(overrides)
    pipe, skipped = filter_pipeline(full)
    pipe.validate()
    report = FilterReport(str(src), str(dst), full.name, skipped_stages=skipped, perf=perf)
    runner = Runner(pipe, counts=True, perf=perf, packet_us=packet_us, packet_events=packet_events)

    with ExitStack() as stack:
        reader = stack.enter_context(open_reader(src, in_format, repair))
        try:
            writer = open_writer(dst, reader.width, reader.height, out_format, metadata=dict(reader.info.metadata))
            # encoding and compressing in a thread of its own overlap the reading and filtering, when a core is
            # free for it; on a busy machine the two threads only queue for the GIL (measured slower: 2 cores,
            # load 8, 8.8 s plain vs 9.7 s in the background)
            writer = BackgroundWriter(writer) if _spare_core() else _Counting(writer)
        except OSError as e:
            raise FormatError(dst, f"cannot create: {e.strerror or e}") from None
        keep = [k for k in _SIDE_STREAMS if k in writer.streams]
        parts: list[Events] = []
        side: dict[str, list] = {k: [] for k in keep}
        pending = 0

        def flush():
            nonlocal parts, pending
            if not parts and not any(side.values()):
                return
            chunk = RecordingChunk(Events.concatenate(parts, reader.width, reader.height))
            for k in keep:
                if side[k]:
                    setattr(chunk, k, type(side[k][0]).concatenate(side[k]))
                    side[k] = []
            try:
                writer.write(chunk)
            except OSError as e:
                raise FormatError(dst, f"write failed: {e.strerror or e}") from None
            parts, pending = [], 0

        try:
            with writer, reading_progress(src, reader, f"{src.name} → {dst.name}", show_progress) as bar:
                try:
                    for res in runner.run(_ProgressSource(src, reader, bar)):
                        pkt = res.packet
                        if pkt is None:
                            continue
                        if len(pkt.events):
                            parts.append(pkt.events)
                            pending += len(pkt.events)
                        for k in keep:
                            s = getattr(pkt, k)
                            if s is not None and len(s):
                                side[k].append(s)
                        if pending >= WRITE_BATCH_EVENTS:
                            flush()
                finally:
                    # also on an error: the packets before it are complete and belong in the output
                    flush()
        except EvsortError as e:
            _fill(report, runner, reader)
            report.events_out = writer.events_written
            report.error = str(e)
            e.report = report
            raise
        except OSError as e:  # the writer's close can fail too
            raise FormatError(dst, f"write failed: {e.strerror or e}") from None
        _fill(report, runner, reader)
        report.events_out = writer.events_written
    return report


_LOADAVG = "/proc/loadavg"


def _runnable_now(loadavg: str) -> int | None:
    """Threads running or ready to run at this instant (``/proc/loadavg``'s 4th field, ``running/total``)."""
    try:
        return int(loadavg.split()[3].split("/")[0])
    except (IndexError, ValueError):
        return None


def _spare_core() -> bool:
    """Whether a core is idle for a second thread: two or more usable, and nothing but this process runs on one.

    Linux counts the threads runnable at this instant (this one included); elsewhere the
    1-minute load average stands in. The average alone misjudged ``evsort bench e2e`` on an
    idle 2-core machine: the runs just before (dv-processing keeps two threads busy) had lifted
    it above 1, so the writer thread stayed off exactly where it pays.
    """
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    if cores < 2:
        return False
    try:
        with open(_LOADAVG, encoding="ascii") as f:
            runnable = _runnable_now(f.read())
    except OSError:
        runnable = None
    if runnable is not None:
        return runnable - 1 <= cores - 2  # the others leave at least one core free
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # Windows
        load = 0.0
    return load <= cores - 1


class _Counting:
    """A writer seen with BackgroundWriter's ``events_written`` count, writing in the caller's thread."""

    def __init__(self, writer):
        self.writer = writer
        self.events_written = 0

    def __getattr__(self, name):
        return getattr(self.writer, name)

    def write(self, chunk) -> None:
        self.writer.write(chunk)
        self.events_written += len(chunk.events)

    def close(self) -> None:
        self.writer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _fill(report: FilterReport, runner, reader) -> None:
    st = runner.stats
    report.packets = st.packets
    report.events_in = st.events_in or 0
    report.meters = list(st.meters)
    report.wall_s = st.wall_s
    report.packet_span_us = st.packet_span_us
    report.processing_ns, report.processing_ns_max = st.processing_ns, st.processing_ns_max
    report.consumer_ns = st.consumer_ns
    report.repaired = dict(reader.repaired)


def print_report(r: FilterReport) -> None:
    """The human summary: one line, then events in/out per stage (and timing with --perf)."""
    from rich.console import Console
    from rich.table import Table

    con = Console(highlight=False, width=None if sys.stdout.isatty() else 200)
    kept = f" ({r.events_out / r.events_in:.1%})" if r.events_in else ""
    print(
        f"{r.source} → {r.target} [{r.pipeline}]: {r.events_in:,} events in, {r.events_out:,} written{kept}, "
        f"{r.packets:,} packets"
    )
    table = Table(show_edge=False)
    cols = ["stage", "kind", "events in", "events out", "kept"]
    if r.perf:
        cols += ["calls", "ms", "ns/event", "Mev/s"]
    for c in cols:
        table.add_column(c, justify="left" if c in ("stage", "kind") else "right")
    for m in r.meters:
        if m.id.startswith("(") and not r.perf:
            continue
        row = [m.id if m.id == m.use or m.id.startswith("(") else f"{m.id} ({m.use})", m.kind]
        if m.kind in ("source", "runner"):
            row += ["", f"{m.events_out:,}" if m.kind == "source" else "", ""]
        else:
            row += [f"{m.events_in:,}", f"{m.events_out:,}", f"{m.kept:.1%}" if m.events_in else ""]
        if r.perf:
            row += [f"{m.calls:,}", f"{m.ns / 1e6:.1f}",
                    f"{m.ns_per_event:.2f}" if m.kind not in ("source", "runner") and m.events_in else "",
                    f"{m.mev_per_s:.1f}" if m.kind not in ("source", "runner") and m.ns else ""]
        table.add_row(*row)
    con.print(table)
    if r.perf:
        con.print(f"wall {r.wall_s:.3f} s: (source) reading and packet cutting, (runner) the runner's own work, "
                  f"writing {r.consumer_ns / 1e6:.1f} ms")
        if r.packets and r.processing_ns:
            span = f"packet span {r.packet_span_us} us + " if r.packet_span_us else ""
            con.print(f"latency per packet: {span}processing {r.processing_ns / r.packets / 1e3:.1f} us mean, "
                      f"{r.processing_ns_max / 1e3:.1f} us max")
    if r.skipped_stages:
        con.print(f"not run by evsort filter (not filters): {', '.join(r.skipped_stages)}")
    if r.repaired:
        why = ", ".join(f"{v:,} {k}" for k, v in r.repaired.items())
        con.print(f"dropped by --repair: {sum(r.repaired.values()):,} events ({why})")
    if r.error is not None:
        con.print(f"stopped at an error; {r.target} holds the {r.events_out:,} events filtered before it")


# ----------------------------------------------------------------------------------
# plugins / config


class _Lines:
    """Plain lines on stdout, styled with ANSI codes on a colour terminal; rich's import alone costs ~0.15 s."""

    _CODES = {"bold": "1", "dim": "2", "red": "31", "cyan": "36"}

    def __init__(self):
        out = sys.stdout
        self.color = out.isatty() and not os.environ.get("NO_COLOR") and os.environ.get("TERM") != "dumb"

    def s(self, text: str, style: str) -> str:
        return f"\x1b[{self._CODES[style]}m{text}\x1b[0m" if self.color else text

    def print(self, line: str = "") -> None:
        print(line)


def _print_stage(d: dict, con: _Lines) -> None:
    """A stage as a few lines: name, kind and summary; where it comes from; one line per parameter and its help."""
    s = con.s
    if d["broken"]:
        con.print(f"{s(d['name'], 'bold')}  {s('broken', 'red')}  ({d['distribution']}): {d['error']}")
        return
    con.print(f"{s(d['name'], 'bold')}  {s(d['kind'], 'cyan')}  {d['summary']}")
    con.print(f"  {s('from ' + d['origin'], 'dim')}")
    if not d["fields"]:
        con.print("  (no parameters)")
    for f in d["fields"]:
        default = "required" if f["required"] else ("none" if f["default"] is None else json.dumps(f["default"]))
        bits = [f"  {s(f['name'], 'bold')}: {f['type']} = {default}"]
        if f["range"]:
            bits.append(f"[{f['range']}]")
        if f["unit"]:
            bits.append(f["unit"])
        con.print("  ".join(bits))
        if f["help"]:
            con.print(s(f"      {f['help']}", "dim"))


def plugins_list(
    as_json: bool = typer.Option(False, "--json", help="Print every stage as a JSON list."),
    markdown: bool = typer.Option(False, "--markdown", help="Print the stage reference as markdown (docs/stages.md)."),
    kind: Optional[str] = typer.Option(
        None, "--kind", help="Only stages of this kind (filter, tracker, object, classifier, sorter, sink)."
    ),
):
    """List every registered pipeline stage with its parameters (type, default, range, unit, help)."""
    from evsort.inspection.stage_listing import describe_stages

    kinds = STAGE_KINDS
    if kind is not None and kind not in kinds:
        from evsort.inspection.registry import did_you_mean

        raise ConfigError(f"--kind {kind!r}: unknown kind{did_you_mean(kind, kinds)} (kinds: {', '.join(kinds)})")
    if markdown:
        from evsort.inspection.config_docs import render_markdown
        from evsort.inspection.registry import registry

        entries = registry.entries()
        if kind is not None:
            entries = [e for e in entries if e.cls is not None and e.cls.kind.value == kind]
        sys.stdout.write(render_markdown(entries))
        return
    described = describe_stages()
    if kind is not None:
        described = [d for d in described if d["kind"] == kind]
    if as_json:
        print(json.dumps(described, indent=1))
        return
    con = _Lines()
    if not described:
        con.print("no stages registered")
    for d in described:
        _print_stage(d, con)
        con.print()
    broken = sum(d["broken"] for d in described)
    con.print(f"{len(described)} stages" + (f", {broken} broken" if broken else ""))


def plugins_show(
    name: str = typer.Argument(..., help="Stage name."),
    as_json: bool = typer.Option(False, "--json", help="Print as JSON."),
):
    """Show one stage: kind, origin, description and parameters."""
    import inspect

    from evsort.inspection.config_docs import describe_entry
    from evsort.inspection.registry import registry

    entry = registry.entry(name)
    d = describe_entry(entry)
    if entry.cls is not None:
        d["description"] = inspect.cleandoc(entry.cls.__doc__ or "")
    if as_json:
        print(json.dumps(d, indent=1))
        return
    con = _Lines()
    _print_stage(d, con)
    if d.get("description"):
        con.print()
        con.print(d["description"])


def config_list(as_json: bool = typer.Option(False, "--json", help="Print as JSON.")):
    """List the pipeline presets shipped with evsort (use them with --config NAME)."""
    import tomllib

    from evsort.inspection import presets

    rows = []
    for n in presets.names():
        head = tomllib.loads(presets.text(n)).get("pipeline", {})
        rows.append({"name": n, "description": head.get("description", "")})
    if as_json:
        print(json.dumps(rows, indent=1))
        return
    for r in rows:
        print(f"{r['name']:<12} {r['description']}")


def config_show(
    config: str = typer.Argument(..., metavar="NAME|PATH", help="Preset name or pipeline TOML file."),
    resolved: bool = typer.Option(
        False, "--resolved", help="Print the pipeline as built: every parameter, overrides applied."
    ),
    set_: list[str] = typer.Option(
        [], "--set", metavar="STAGE.FIELD=VALUE", help="Override a parameter (with --resolved; repeatable)."
    ),
):
    """Print a preset's (or a pipeline file's) TOML."""
    from evsort.inspection.pipeline import Pipeline
    from evsort.inspection.presets import resolve

    if set_ and not resolved:
        raise ConfigError("--set needs --resolved (the file's own text does not change)")
    if not resolved:
        text, _, _ = resolve(config)
        sys.stdout.write(text)
        return
    pipe = Pipeline.load(config)
    pipe.apply_overrides(set_)
    pipe.validate()
    sys.stdout.write(pipe.to_toml())


def filter_cmd(
    src: Path = typer.Argument(..., metavar="IN", help="Recording to read.", show_default=False),
    dst: Path = typer.Argument(
        ...,
        metavar="OUT",
        help="File to write; its extension picks the format unless --format is given.",
        show_default=False,
    ),
    config: str = typer.Option(
        ..., "--config", "-c", metavar="NAME|PATH", help="Preset name (see `evsort config list`) or pipeline TOML file."
    ),
    set_: list[str] = typer.Option(
        [], "--set", metavar="STAGE.FIELD=VALUE", help="Override a parameter, e.g. stc.dt_us=2000 (repeatable)."
    ),
    packet_us: Optional[int] = typer.Option(
        None, "--packet-us", help="Packets of N µs (default: the pipeline's, 500)."
    ),
    packet_events: Optional[int] = typer.Option(
        None, "--packet-events", help="Packets of N events instead of by time."
    ),
    perf: bool = typer.Option(
        False, "--perf", help="Time every stage (ns/event, Mev/s) like jAER's performance meter."
    ),
    format: Optional[str] = typer.Option(
        None, "--format", "-f", help="Output format name; default: chosen by OUT's extension."
    ),
    input_format: Optional[str] = typer.Option(
        None, "--input-format", help="Read IN as this format instead of detecting it."
    ),
    repair: bool = typer.Option(
        False, "--repair", help="Drop events that break the rules instead of stopping, and report how many."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar and no summary."),
):
    """Run a pipeline's filter stages over a recording and write the filtered events."""
    from ._reading import print_error, progress_enabled

    try:
        report = filter_file(src, dst, config, set_, packet_us=packet_us, packet_events=packet_events, perf=perf,
                             out_format=format, in_format=input_format, repair=repair,
                             show_progress=progress_enabled(quiet or as_json))
    except EvsortError as e:
        partial = getattr(e, "report", None)
        if partial is not None and not quiet:
            if as_json:
                print(json.dumps(partial.as_dict(), indent=1))
            else:
                print_report(partial)
            sys.stdout.flush()
        print_error(src, e)
        raise typer.Exit(2)
    if as_json:
        print(json.dumps(report.as_dict(), indent=1))
    elif not quiet:
        print_report(report)


def bench_runner(
    packets: int = typer.Option(20_000, "--packets", min=100, help="Packets to run (2000 = one second at 500 us)."),
    events_per_packet: int = typer.Option(50, "--events-per-packet", min=1, help="Events in each packet."),
    as_json: bool = typer.Option(False, "--json", help="Print the rows as JSON."),
):
    """Per-packet cost of the pipeline runner with no-op stages (plain, counts, --perf), and of packet cutting."""
    from ..bench.pipeline import runner_rows
    from ..bench.rows import emit

    emit(runner_rows(packets, events_per_packet), as_json, title="evsort bench runner")


def register(app: typer.Typer) -> None:
    from . import main

    main.bench_app.command("runner")(bench_runner)
    app.command("filter")(filter_cmd)
    plugins = typer.Typer(help="Pipeline stages installed (built-in and third-party).", no_args_is_help=True)
    plugins.command("list")(plugins_list)
    plugins.command("show")(plugins_show)
    app.add_typer(plugins, name="plugins")
    config = typer.Typer(help="Pipeline presets and files.", no_args_is_help=True)
    config.command("list")(config_list)
    config.command("show")(config_show)
    app.add_typer(config, name="config")
