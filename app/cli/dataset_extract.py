"""``evsort dataset extract``: object samples from recordings, via the tracker, into a labelled data set."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Optional

import typer

from evsort.inspection.errors import ConfigError, FormatError

#: Events the data-set writers buffer before writing: small, since samples arrive one by one anyway
#: and the writers' default (1 Mi events) would hold a short recording's objects in memory whole.
FLUSH_EVENTS = 1 << 16


def _truth_for(rec: Path, truth: Optional[Path], n_files: int) -> dict:
    path = truth
    if path is None or (n_files > 1 and path.is_dir()):
        base = path if path is not None else rec.parent
        path = base / (rec.name.split(".")[0] + ".truth.json")
    try:
        return json.loads(Path(path).read_text())
    except OSError as e:
        raise FormatError(path, f"cannot read ground truth: {e.strerror}") from None
    except ValueError as e:
        raise FormatError(path, f"ground truth is not valid JSON: {e}") from None


def register(app: typer.Typer) -> None:
    from .dataset_cli import dataset_app

    @dataset_app.command("extract")
    def extract(
        files: list[Path] = typer.Argument(..., help="Recordings to cut objects from."),
        truth: Optional[Path] = typer.Option(
            None,
            "--truth",
            help=(
                "Ground truth .truth.json (one file), or a folder of them; labels come from the truth object each "
                "track follows."
            ),
        ),
        label: Optional[str] = typer.Option(
            None, "--label", help="Give every object this label (a recording of one class)."
        ),
        config: str = typer.Option("freefall", "--config", "-c", help="Preset name or pipeline TOML with a tracker."),
        set_: list[str] = typer.Option([], "--set", help="Override a parameter: stage.field=value (repeatable)."),
        out: Path = typer.Option(..., "--out", "-o", help="Data-set file (.h5) to write."),
        append: bool = typer.Option(False, "--append", help="Append to an existing data set instead of replacing it."),
    ):
        """Track objects in FILES and store each as a labelled sample (the data-set format of `dataset make`)."""
        from evsort.datasets.objects_h5 import ObjectDataset, ObjectDatasetWriter
        from evsort.inspection.track_eval import TrackingScorer, truth_objects

        from .track_cli import track_records

        if (truth is None) == (label is None):
            raise ConfigError("give exactly one of --truth FILE (labels from ground truth) or --label NAME")
        if truth is not None and len(files) > 1 and not truth.is_dir():
            raise ConfigError("with several recordings, --truth must be a folder holding <name>.truth.json for each")
        if not out.parent.exists():
            raise FormatError(out, f"output folder {out.parent} does not exist")
        writer = None
        kept = dropped = 0

        def write(s) -> None:
            nonlocal writer, kept
            if writer is None:
                writer = ObjectDatasetWriter(
                    out,
                    s.roi_size,
                    s.sensor_size,
                    mode="a" if append else "w",
                    generator={"tool": "evsort dataset extract", "config": config, "overrides": list(set_)},
                    flush_events=FLUSH_EVENTS,
                )
            writer.append(s)
            kept += 1

        try:
            for rec in files:
                if truth is None:

                    def take(s) -> None:
                        s.label = label
                        write(s)

                    records, stats = track_records(rec, config, set_, on_sample=take)
                    print(f"{rec}: {len(records)} objects", file=sys.stderr)
                    continue
                # The label of a sample comes from a one-to-one matching over all the recording's objects,
                # known only at its end: samples wait in a scratch data set beside the output (on disk, not
                # in memory), then the matched ones are copied over with their labels, in tracking order.
                objs = truth_objects(_truth_for(rec, truth, len(files)))
                scorer = TrackingScorer.for_objects(objs)
                scratch = out.parent / f".{out.name}.{os.getpid()}.extract.h5"
                pending: list = []

                def hold(s) -> None:
                    if not pending:
                        pending.append(ObjectDatasetWriter(
                            scratch, s.roi_size, s.sensor_size, compression="lzf", flush_events=FLUSH_EVENTS
                        ))
                    pending[0].append(s)
                    scorer.add(s)

                try:
                    records, stats = track_records(rec, config, set_, on_sample=hold)
                    if pending:
                        pending.pop().close()
                    pairs = scorer.matches()
                    if pairs:
                        with ObjectDataset(scratch) as held:
                            for i, j in pairs:
                                s = held[i]
                                s.label = objs[j].get("label")
                                write(s)
                finally:
                    if pending:
                        pending.pop().close()
                    scratch.unlink(missing_ok=True)
                dropped += len(records) - len(pairs)
                print(f"{rec}: {len(pairs)} objects", file=sys.stderr)
        finally:
            if writer is not None:
                writer.close()
        if writer is None:
            raise ConfigError("no objects were found in the recordings; nothing written")
        msg = f"wrote {kept} samples to {out}"
        if dropped:
            msg += f" ({dropped} tracked objects matched no truth object and were left out)"
        print(msg)
