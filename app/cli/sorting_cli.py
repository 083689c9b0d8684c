"""``evsort classify``, ``score-sorting`` and ``run``: sorting decisions for files, folders and live streams.

``evsort classify FILE_OR_DIR... --config PRESET --model MODEL --out results.csv``
runs the whole pipeline (filters, tracker, classifier, sorter) over every
recording, one task per recording on local processes (``--jobs N``) or a Dask
cluster (``--engine dask [--scheduler ADDR]``), and writes one row per object
(:mod:`evsort.inspection.results`). Each recording is committed atomically, so
``--resume`` continues an interrupted run without lost or duplicated rows. A
recording that cannot be read is reported in the summary and the database's
``failed`` table; the others complete, and the exit code is 1.

``evsort run --source tcp://HOST:PORT`` sorts a live DV network stream (or a
file) in real time, writing each decision to the sinks as it is made.

``evsort score-sorting RESULTS --truth T.json`` scores a results file against
the simulator's ground truth.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import typer

from evsort.inspection.errors import ConfigError

__all__ = ["register", "score_table", "summary_table"]


def summary_table(summary: dict, title: str = "summary"):
    """A rich table of :func:`evsort.inspection.batch.summarize`'s figures."""
    from rich.table import Table

    t = Table(title=title)
    t.add_column("class / decision")
    t.add_column("objects", justify="right")
    for k, v in summary["by_class_decision"].items():
        t.add_row(k, str(v))
    t.add_section()

    def fmt(x, nd=1):
        return "—" if x is None else f"{x:,.{nd}f}"

    t.add_row("events/s", fmt(summary["events_per_s"], 0))
    rtf = summary["real_time_factor"]
    t.add_row("real-time factor (per recording)", "—" if not rtf else fmt(rtf, 1 if rtf >= 1 else 3) + "×")
    if summary.get("job_wall_s"):
        t.add_row("job wall time (s)", fmt(summary["job_wall_s"], 2))
    sl, pl = summary["stream_latency_us"], summary["processing_latency_us"]
    t.add_row("stream latency p50 / p99 (µs)", f"{fmt(sl['p50'])} / {fmt(sl['p99'])}")
    t.add_row("processing latency p50 / p99 (µs)", f"{fmt(pl['p50'])} / {fmt(pl['p99'])}")
    if summary["failed"]:
        t.add_section()
        for f in summary["failed"]:
            t.add_row(f"[red]failed[/] {f['recording']}", f["error"])
    return t


def score_table(score, title: str = "against the ground truth"):
    from rich.table import Table

    t = Table(title=title)
    for c in (
        "truth objects",
        "matched",
        "correct",
        "wrongly ejected",
        "missed",
        "late",
        "unsure",
        "eject-time error |p99| (µs)",
    ):
        t.add_column(c, justify="right")
    e = score.eject_time_error_us
    t.add_row(
        str(score.truth_objects),
        str(score.matched),
        str(score.correct),
        str(score.wrongly_ejected),
        str(score.missed),
        str(score.late),
        str(score.unsure),
        "—" if e["abs_p99"] is None else f"{e['abs_p99']:.0f}",
    )
    return t


def _sinks(outs: list[str], append: bool = False):
    from evsort.inspection.sinks import SinkSet, open_sink

    return SinkSet([open_sink(o, append) for o in outs])


def classify_command(
    inputs, config, model, out, db, jobs, engine, scheduler, resume, overrides, as_json, quiet=False
) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from evsort.inspection.batch import (
        BatchJob,
        expand_inputs,
        prepare_pipeline,
        summarize,
    )
    from evsort.plugins.sinks.stages import take_result_sinks

    con = Console(stderr=True, quiet=quiet or as_json)
    pipe = prepare_pipeline(config, overrides, model)
    paths = expand_inputs(inputs)
    if not paths:
        raise ConfigError("no recordings given")
    stage_sinks = take_result_sinks(pipe, append=resume)  # the job writes them, one recording at a time
    job = BatchJob(
        paths,
        pipe.to_spec(),
        out,
        db=db,
        jobs=jobs,
        engine=engine,
        scheduler=scheduler,
        resume=resume,
        model=str(model or ""),
        base_dir=str(pipe.base_dir) if pipe.base_dir else None,
        sinks=stage_sinks,
    )
    t0 = time.perf_counter()
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeRemainingColumn(),
        console=con,
        transient=True,
        disable=quiet or as_json,
    ) as bars:
        files = bars.add_task(f"{len(paths)} recordings", total=len(paths))
        per_file: dict[str, int] = {}

        def progress(path, fraction):
            task = per_file.get(path)
            if task is None:
                task = per_file[path] = bars.add_task(f"  {Path(path).name}", total=1.0)
            bars.update(task, completed=fraction)

        def on_result(i, res):
            bars.advance(files)
            task = per_file.pop(res.recording, None)
            if task is not None:
                bars.remove_task(task)
            if not res.ok:
                con.print(f"[red]failed[/] {res.recording}: {res.error}")

        results = job.run(on_result=on_result, progress=progress)
    wall = time.perf_counter() - t0
    summ = summarize(results)
    summ["job_wall_s"] = wall
    summ["skipped_as_done"] = len(job.skipped)
    summ["failed_sinks"] = job.sink_errors
    if as_json:
        print(json.dumps(summ, indent=2))
    elif not quiet:
        Console().print(
            summary_table(
                summ,
                f"{summ['objects']} objects in {len(results)} recordings ({len(job.skipped)} already done) → {out}",
            )
        )
    return 1 if job.failed else 0


def register(app: typer.Typer) -> None:
    @app.command("classify")
    def classify(
        inputs: list[Path] = typer.Argument(..., help="Recordings, or folders of recordings."),
        config: str = typer.Option(
            ..., "--config", "-c", help="Preset name (freefall, conveyor) or pipeline TOML file."
        ),
        model: Path | None = typer.Option(
            None, "--model", "-m", help="Model file for the classifier stage (evsort train)."
        ),
        out: Path = typer.Option(Path("results.csv"), "--out", "-o", help="CSV written with one row per object."),
        db: Path | None = typer.Option(
            None, "--db", help="Also write a SQLite database (runs, objects, failed tables)."
        ),
        jobs: int = typer.Option(1, "--jobs", "-j", help="Worker processes (local) or LocalCluster workers (dask)."),
        engine: str = typer.Option("local", "--engine", help="local (process pool) or dask."),
        scheduler: str | None = typer.Option(
            None, "--scheduler", help="Dask scheduler address (default: a LocalCluster)."
        ),
        resume: bool = typer.Option(
            False, "--resume", help="Continue an interrupted run (recordings already committed are kept)."
        ),
        set_: list[str] = typer.Option([], "--set", help="Override a parameter: stage.field=value (repeatable)."),
        as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    ):
        """Classify and sort every object in recordings; one row per object, committed per recording."""
        raise typer.Exit(
            classify_command(inputs, config, model, out, db, jobs, engine, scheduler, resume, set_, as_json)
        )

    @app.command("score-sorting")
    def score_sorting(
        results: Path = typer.Argument(..., help="Results CSV (evsort classify / run)."),
        truth: Path = typer.Option(..., "--truth", help="The recording's ground truth (.truth.json)."),
        config: str | None = typer.Option(
            None, "--config", "-c", help="Pipeline whose eject stage sorted (default: the truth's scene preset)."
        ),
        recording: str | None = typer.Option(
            None, "--recording", help="Only rows of this recording (default: the one named like the truth file)."
        ),
        set_: list[str] = typer.Option([], "--set", help="Override a parameter: stage.field=value (repeatable)."),
        as_json: bool = typer.Option(False, "--json", help="Print the score as JSON."),
    ):
        """Score sorting results against ground truth: correct, wrongly ejected, missed, late, purity, yield,
        eject-time error."""
        from rich.console import Console

        score = score_results(results, truth, config, recording, set_)
        if as_json:
            print(json.dumps(score.as_dict(), indent=2, default=str))
            return
        con = Console()
        con.print(score_table(score))
        from rich.table import Table

        t = Table(title="per class")
        for c in ("class", "bin", "objects", "yield", "purity"):
            t.add_column(c, justify="right")
        for c, v in score.per_class.items():
            t.add_row(
                c,
                v["bin"],
                str(v["objects"]),
                "—" if v["yield"] is None else f"{v['yield']:.0%}",
                "—" if v["purity"] is None else f"{v['purity']:.0%}",
            )
        con.print(t)

    @app.command("run")
    def run(
        source: str = typer.Option(
            ..., "--source", "-s", help="tcp://HOST:PORT (a DV network event stream) or a recording."
        ),
        config: str = typer.Option(..., "--config", "-c", help="Preset name or pipeline TOML file."),
        model: Path | None = typer.Option(None, "--model", "-m", help="Model file for the classifier stage."),
        sink: list[str] = typer.Option(
            [],
            "--sink",
            help="Where decisions go: FILE.csv, FILE.jsonl, FILE.sqlite, udp://HOST:PORT, stdout "
            "(repeatable; default: the pipeline's sink stages, else stdout).",
        ),
        set_: list[str] = typer.Option([], "--set", help="Override a parameter: stage.field=value (repeatable)."),
        stall_s: float = typer.Option(2.0, "--stall-s", help="End a live stream after this long without events."),
        connect_s: float = typer.Option(10.0, "--connect-s", help="Keep trying to connect this long."),
    ):
        """Sort a live network stream (or a file) in real time, writing every decision to the sinks as it is made."""
        rc = run_command(source, config, model, sink, set_, stall_s, connect_s)
        raise typer.Exit(rc)


def score_results(results: Path, truth: Path, config: str | None, recording: str | None, overrides=()):
    from evsort.inspection.pipeline import Pipeline
    from evsort.inspection.sinks import read_csv_rows
    from evsort.inspection.sorting_sim import SortingSimulator, load_truth

    tr = load_truth(truth)
    pipe = Pipeline.load(config or tr.get("scene", "conveyor"))
    pipe.apply_overrides(overrides)
    sorters = [s for s in pipe.steps if s.use == "eject"]
    if not sorters:
        raise ConfigError(f"pipeline {pipe.name!r} has no eject stage to take the ejection line from")
    if not Path(results).exists():
        raise ConfigError(f"{results}: no such results file")
    rows = read_csv_rows(results)
    recs = sorted({str(r.get("recording")) for r in rows})
    if recording is None and len(recs) > 1:
        stem = Path(truth).name.split(".")[0]
        hits = [r for r in recs if Path(r).name.split(".")[0] == stem]
        if len(hits) != 1:
            raise ConfigError(f"{results} holds {len(recs)} recordings; pick one with --recording ({', '.join(recs)})")
        recording = hits[0]
    if recording is not None:
        rows = [
            r for r in rows if str(r.get("recording")) == recording or Path(str(r.get("recording"))).name == recording
        ]
    return SortingSimulator.from_sorter_config(tr, sorters[0].stage.config).score(rows)


def run_command(source: str, config: str, model, sinks: list[str], overrides, stall_s: float, connect_s: float) -> int:
    """Stream ``source`` through the pipeline; every packet's decisions go to the sinks at once."""
    import uuid

    from evsort.inspection.batch import config_hash, prepare_pipeline
    from evsort.inspection.io import open_recording
    from evsort.inspection.io.network import NetworkSource, is_network_url
    from evsort.inspection.results import decision_row
    from evsort.inspection.runner import Runner
    from evsort.inspection.sinks import RunInfo
    from evsort.plugins.sinks.stages import take_result_sinks

    pipe = prepare_pipeline(config, overrides, model)
    stage_sinks = take_result_sinks(pipe)
    if not sinks and not stage_sinks:
        sinks = ["stdout"]
    out = _sinks(sinks)
    out.sinks += stage_sinks
    src = (
        NetworkSource(source, stall_s=stall_s, connect_s=connect_s)
        if is_network_url(source)
        else open_recording(source)
    )
    run = RunInfo(uuid.uuid4().hex[:12], source, config_hash(pipe.to_spec()), str(model or ""))
    n = 0
    try:
        with src:
            for res in Runner(pipe).run(src):
                if res.decisions or res.revisions:
                    # revisions are correction records: the same object again, with the refined firing time
                    rows = [decision_row(d, source) for d in (*res.decisions, *res.revisions)]
                    n += len(res.decisions)
                    out.write(run, rows)
    except KeyboardInterrupt:
        print("evsort: interrupted; decisions so far are kept", file=sys.stderr)
    finally:
        run.ended = time.time()
        out.close()
    why = getattr(src, "ended_by", None)
    print(f"evsort run: {n} decisions" + (f"; the stream {why}" if why else ""), file=sys.stderr)
    return 1 if out.errors else 0
