"""``evsort track``: run a pipeline with a tracker over a recording and list the objects it found."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from evsort.inspection.errors import ConfigError, FormatError


def _run_tracker(path, config: str, overrides, on_sample):
    """Run the pipeline ``config`` over ``path``, calling ``on_sample`` per object handed on; return the run stats."""
    from evsort.inspection.io import open_recording
    from evsort.inspection.pipeline import Pipeline
    from evsort.inspection.runner import Runner
    from evsort.inspection.stages import StageKind

    pipe = Pipeline.load(config)
    pipe.apply_overrides(overrides)
    if not any(s.kind == StageKind.TRACKER for s in pipe.enabled_steps()):
        raise ConfigError(
            f"pipeline {pipe.name!r} has no enabled tracker stage; add one, e.g. [[stage]] use = \"meanshift\""
        )
    runner = Runner(pipe)
    with open_recording(path) as reader:
        for res in runner.run(reader):
            for s in res.samples:
                on_sample(s)
    return runner.stats


def track_records(path, config: str, overrides=(), on_sample=None):
    """Run the pipeline ``config`` over ``path``; return ([ObjectRecord], run stats).

    Each sample goes to ``on_sample`` (write it, score it, hand it on) and is then let go:
    only its :class:`~evsort.inspection.object_record.ObjectRecord` is kept, so memory does
    not grow with the objects' events.
    """
    from evsort.inspection.object_record import ObjectRecord

    records = []

    def take(s):
        if on_sample is not None:
            on_sample(s)
        records.append(ObjectRecord.from_sample(s))

    stats = _run_tracker(path, config, overrides, take)
    return records, stats


def track_file(path, config: str, overrides=(), on_sample=None):
    """Run the pipeline ``config`` over ``path``; return (samples, run stats). Calls ``on_sample`` per object.

    Keeps every sample with its events: for short recordings and tests. Front ends use
    :func:`track_records`, whose memory does not grow with the recording.
    """
    samples = []

    def take(s):
        samples.append(s)
        if on_sample is not None:
            on_sample(s)

    stats = _run_tracker(path, config, overrides, take)
    return samples, stats


def register(app: typer.Typer) -> None:
    @app.command("track")
    def track(
        file: Path = typer.Argument(..., help="Recording to track objects in."),
        config: str = typer.Option(
            "freefall", "--config", "-c", help="Preset name (freefall, conveyor) or pipeline TOML file."
        ),
        out: Optional[Path] = typer.Option(
            None, "--out", "-o", help="Write one JSON object per tracked object (JSON Lines)."
        ),
        set_: list[str] = typer.Option([], "--set", help="Override a parameter: stage.field=value (repeatable)."),
        truth: Optional[Path] = typer.Option(
            None, "--truth", help="Ground truth (.truth.json) to score the tracking against."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print the summary (and score) as JSON."),
    ):
        """Track objects in FILE and list them (id, times, fully-visible span, events)."""
        from rich.console import Console
        from rich.table import Table

        from evsort.inspection.tracks_jsonl import write_record

        scorer = None
        if truth is not None:
            from evsort.inspection.track_eval import TrackingScorer

            try:
                truth_d = json.loads(Path(truth).read_text())
            except (OSError, ValueError) as e:
                raise FormatError(truth, f"cannot read ground truth: {e}") from None
            scorer = TrackingScorer(truth_d)
        fh = None
        if out is not None:
            if not out.parent.exists():
                raise FormatError(out, f"output folder {out.parent} does not exist")
            fh = open(out, "w", encoding="utf-8")

        def take(s):
            # the sample is written and scored here, then let go: only its small record stays
            if fh is not None:
                write_record(fh, s)
            if scorer is not None:
                scorer.add(s)

        try:
            records, stats = track_records(file, config, set_, on_sample=take)
        finally:
            if fh is not None:
                fh.close()
        score = scorer.score() if scorer is not None else None
        if as_json:
            print(json.dumps({"file": str(file), "objects": len(records), "score": score.as_dict() if score else None}))
            return
        con = Console()
        table = Table(title=f"{file.name}: {len(records)} objects")
        for c in ("id", "t start ms", "t end ms", "fully visible ms", "handoff ms", "events", "mean v px/ms"):
            table.add_column(c, justify="right")
        for s in records:
            fv = s.fully_visible_us
            v = s.mean_velocity_px_per_ms
            table.add_row(
                str(s.object_id), f"{s.t_start_us / 1000:.1f}", f"{s.t_end_us / 1000:.1f}",
                f"{fv[0] / 1000:.1f}–{fv[1] / 1000:.1f}" if fv else "—",
                f"{s.handoff_us / 1000:.1f}" if s.handoff_us is not None else "—",
                f"{s.n_events:,}", f"({v[0]:.2f}, {v[1]:.2f})",
            )
        con.print(table)
        if score is not None:
            con.print(
                f"truth {score.truth_objects}, found {score.found_objects}: recall {score.recall:.1%}, precision "
                f"{score.precision:.1%}, "
                f"centre RMS {score.centre_rms_px:.2f} px, identity switches {score.identity_switches}, "
                f"span error start {score.span_start_error_us / 1000:.2f} ms / end "
                f"{score.span_end_error_us / 1000:.2f} ms"
            )
        if out is not None:
            print(f"wrote {len(records)} objects to {out}", file=sys.stderr)
