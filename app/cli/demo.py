"""``evsort demo``: the README's main job on the bundled demo recordings.

For each bundled scene it shows what the file holds (``evsort info``), runs the
scene's preset pipeline — hot pixels, background-activity filter, tracker — and
lists the objects found, scored against the recording's ground truth.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

SCENES = {"freefall": "freefall", "conveyor": "conveyor"}


def register(app: typer.Typer) -> None:
    @app.command("demo")
    def demo(
        scene: Optional[str] = typer.Option(None, "--scene", help="Only this scene (freefall or conveyor)."),
        out_dir: Optional[Path] = typer.Option(None, "--out-dir", help="Also write tracks.jsonl per scene here."),
    ):
        """Track the objects in the bundled demo recordings and score them against their ground truth."""
        from rich.console import Console
        from rich.table import Table

        from evsort.datasets import demo as bundled
        from evsort.inspection.errors import ConfigError
        from evsort.inspection.track_eval import score_tracking
        from evsort.inspection.tracks_jsonl import write_record

        from .info import inspect_file
        from .track_cli import track_file

        con = Console()
        names = [scene] if scene else list(SCENES)
        for name in names:
            if name not in SCENES:
                raise ConfigError(f"unknown demo scene {name!r}; choose one of {', '.join(SCENES)}")
            rec = bundled.path(name)
            info = inspect_file(rec)
            con.rule(f"[bold]{name}[/]: {rec.name}")
            streams = info["streams"]
            streams = [f"{k} {v:,}" for k, v in streams.items()] if isinstance(streams, dict) else list(streams)
            con.print(
                f"{info['format']}, {info['width']}×{info['height']}, {info['events']:,} events over "
                f"{info['duration_us'] / 1e6:.3f} s, streams: {', '.join(streams)}"
            )
            fh = None
            if out_dir is not None:
                out_dir.mkdir(parents=True, exist_ok=True)
                fh = open(out_dir / f"{name}.tracks.jsonl", "w", encoding="utf-8")
            try:
                samples, stats = track_file(
                    rec, SCENES[name], on_sample=(lambda s: write_record(fh, s)) if fh else None
                )
            finally:
                if fh is not None:
                    fh.close()
            truth = json.loads(bundled.truth_path(name).read_text())
            score = score_tracking(samples, truth)
            by_id = {p["object_id"]: p for p in score.per_object}
            table = Table(title=f"{len(samples)} objects tracked with preset '{SCENES[name]}'")
            for c in ("id", "true class", "fully visible (ms)", "events", "centre RMS (px)"):
                table.add_column(c, justify="right")
            for s in samples:
                fv = s.fully_visible_us
                p = by_id.get(s.object_id, {})
                table.add_row(
                    str(s.object_id), str(p.get("label", "—")),
                    f"{fv[0] / 1000:.1f}–{fv[1] / 1000:.1f}" if fv else "—", f"{s.n_events:,}",
                    f"{p['rms_px']:.2f}" if p else "—",
                )
            con.print(table)
            con.print(
                f"against ground truth: {score.matched}/{score.truth_objects} objects found "
                f"(recall {score.recall:.0%}, precision {score.precision:.0%}), centre RMS {score.centre_rms_px:.2f} "
                "px, "
                f"identity switches {score.identity_switches}"
            )
