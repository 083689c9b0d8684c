"""``evsort track``: run a pipeline with a tracker over a recording and list the objects it found."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from evsort.inspection.errors import ConfigError, FormatError


def track_file(path, config: str, overrides=(), on_sample=None):
    """Run the pipeline ``config`` over ``path``; return (samples, run stats). Calls ``on_sample`` per object."""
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
    samples = []
    runner = Runner(pipe)
    with open_recording(path) as reader:
        for res in runner.run(reader):
            for s in res.samples:
                samples.append(s)
                if on_sample is not None:
                    on_sample(s)
    return samples, runner.stats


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

        fh = None
        if out is not None:
            if not out.parent.exists():
                raise FormatError(out, f"output folder {out.parent} does not exist")
            fh = open(out, "w", encoding="utf-8")
        try:
            samples, stats = track_file(file, config, set_, on_sample=(lambda s: write_record(fh, s)) if fh else None)
        finally:
            if fh is not None:
                fh.close()
        score = None
        if truth is not None:
            from evsort.inspection.track_eval import score_tracking

            try:
                truth_d = json.loads(Path(truth).read_text())
            except (OSError, ValueError) as e:
                raise FormatError(truth, f"cannot read ground truth: {e}") from None
            score = score_tracking(samples, truth_d)
        if as_json:
            print(json.dumps({"file": str(file), "objects": len(samples), "score": score.as_dict() if score else None}))
            return
        con = Console()
        table = Table(title=f"{file.name}: {len(samples)} objects")
        for c in ("id", "t start ms", "t end ms", "fully visible ms", "handoff ms", "events", "mean v px/ms"):
            table.add_column(c, justify="right")
        for s in samples:
            fv = s.fully_visible_us
            v = s.track[:, 3:5].mean(axis=0) if len(s.track) else (0, 0)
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
            print(f"wrote {len(samples)} objects to {out}", file=sys.stderr)
