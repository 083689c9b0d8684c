"""``evsort dataset make | cut | info | split`` and ``evsort bench dataset``: labelled object data sets (HDF5).

``make`` simulates a scene and cuts its objects out along the ground truth;
``cut`` does the same for recordings on disk that have a ``.truth.json``;
``info`` describes a data-set file from its index alone; ``split`` writes a
stratified, seeded train / validation / test split as new files
``<stem>.train.h5``, ``<stem>.val.h5``, ``<stem>.test.h5`` plus a manifest
``<stem>.split.json`` listing which rows of the original went where.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import typer

from evsort.inspection.errors import ConfigError, FormatError

dataset_app = typer.Typer(
    help="Labelled object data sets: build from the synthetic scenes, describe, split.", no_args_is_help=True
)


def _stats(values: np.ndarray) -> dict:
    if not len(values):
        return {"min": None, "median": None, "mean": None, "max": None}
    return {
        "min": int(values.min()),
        "median": float(np.median(values)),
        "mean": float(values.mean()),
        "max": int(values.max()),
    }


def describe_dataset(path: Path) -> dict:
    """The ``--json`` object of ``evsort dataset info`` (read from the index, no events decoded)."""
    from evsort.datasets.objects_h5 import ObjectDataset

    with ObjectDataset(path) as ds:
        idx = ds.index
        frames = np.maximum(idx["frame_count"], 0)
        counts = ds.class_counts()
        return {
            "path": str(path),
            "samples": len(ds),
            "classes": ds.class_names,
            "class_counts": {("(unlabelled)" if k is None else k): v for k, v in counts.items()},
            "roi_size": ds.roi_size,
            "sensor_size": list(ds.sensor_size),
            "events": int(idx["event_count"].sum()),
            "events_per_sample": _stats(idx["event_count"]),
            "duration_us_per_sample": _stats(idx["t_end_us"] - idx["t_start_us"]),
            "samples_with_frames": int((idx["frame_count"] > 0).sum()),
            "frames": int(frames.sum()),
            "samples_fully_visible": int(idx["has_fully_visible"].sum()),
            "samples_windowed": int(idx["has_window"].sum()),
            "sources": len(ds._sources),
            "format_version": ds.metadata["format_version"],
            "complete": ds.metadata["complete"],
            "generator": ds.generator,
            "file_bytes": path.stat().st_size,
        }


def describe_sample(path: Path, i: int) -> dict:
    """One sample's fields (``evsort dataset info FILE --sample I``)."""
    from evsort.datasets.objects_h5 import ObjectDataset

    with ObjectDataset(path) as ds:
        try:
            s = ds[i]
        except IndexError:
            raise ConfigError(f"{path}: no sample {i}; the file holds {len(ds)} samples (0 … {len(ds) - 1})") from None
        return {
            "index": i,
            "object_id": s.object_id,
            "label": s.label,
            "source": s.source,
            "events": s.n_events,
            "on_events": int((s.events.p > 0).sum()),
            "t_start_us": s.t_start_us,
            "t_end_us": s.t_end_us,
            "fully_visible_us": list(s.fully_visible_us) if s.fully_visible_us else None,
            "window_us": list(s.window_us) if s.window_us else None,
            "track_points": int(s.track.shape[0]),
            "mean_speed_px_per_ms": float(np.hypot(s.track[:, 3], s.track[:, 4]).mean()) if len(s.track) else None,
            "frames": None if s.frames is None else len(s.frames),
            "sensor_size": list(s.sensor_size),
        }


def _print(d: dict, title: str) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.panel import Panel
    from rich.table import Table

    g = Table.grid(padding=(0, 2))
    g.add_column(style="bold cyan", justify="right")
    g.add_column()
    for k, v in d.items():
        if k == "path":
            continue
        if isinstance(v, dict):
            v = ", ".join(f"{a}: {_fmt(b)}" for a, b in v.items())
        elif isinstance(v, list):
            v = " × ".join(str(x) for x in v) if k.endswith("size") else ", ".join(str(x) for x in v)
        else:
            v = _fmt(v)
        text = str(v)
        if len(text) > 160:
            text = text[:157] + "..."
        g.add_row(k.replace("_", " "), escape(text))
    Console().print(Panel(g, title=f"[bold]{escape(title)}", title_align="left", expand=False))


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.1f}"
    if isinstance(v, int) and not isinstance(v, bool):
        return f"{v:,}"
    if isinstance(v, (dict, list)):
        return json.dumps(v)
    return str(v)


@dataset_app.command("make")
def make(
    scene: str = typer.Option(
        ..., "--scene", help="balls (free fall, 4 ring classes, ROI 60) or beans (conveyor, white / borlotti, ROI 90)."
    ),
    out: Path = typer.Option(..., "--out", "-o", help="The .h5 file to write."),
    per_class: int = typer.Option(
        None,
        "--per-class",
        help="Samples per class (default: the paper's sizes, balls 4 × 2000, beans 9353 / 9451).",
        show_default=False,
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the whole data set."),
    jobs: int = typer.Option(1, "--jobs", "-j", help="Worker processes simulating batches in parallel."),
    batch_objects: int = typer.Option(
        None, "--batch-objects", help="Objects per simulated recording (default: per scene).", show_default=False
    ),
    span: str = typer.Option(
        "in_view",
        "--span",
        help=(
            "Keep each object's events while in view (in_view) or only while its ROI is wholly on the sensor "
            "(fully_visible)."
        ),
    ),
    compression: str = typer.Option("gzip", "--compression", help="gzip, lzf or none."),
    param: list[str] = typer.Option(
        [],
        "--param",
        "-p",
        metavar="KEY=VALUE",
        help="A simulator parameter: a number, lo,hi for a range, true/false (repeatable), e.g. noise_hz=0.1.",
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress lines."),
):
    """Simulate a scene and write its objects, cut out along the ground truth, as a labelled data set."""
    from evsort.datasets.make import build_dataset
    from evsort.datasets.synthetic.params import parse_cli_value

    simulate_params = {}
    for item in param:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--param {item!r}: expected KEY=VALUE")
        simulate_params[key.strip()] = parse_cli_value(value)

    if out.exists() and out.is_dir():
        raise FormatError(out, "is a directory; give an output file name")
    progress = None if quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    report = build_dataset(
        scene,
        out,
        per_class=per_class,
        seed=seed,
        jobs=jobs,
        batch_objects=batch_objects,
        span=span,
        compression=compression,
        simulate_params=simulate_params,
        progress=progress,
    )
    counts = ", ".join(f"{k} {v}" for k, v in report.class_counts.items())
    dropped = f"; {sum(report.dropped.values())} surplus objects dropped" if report.dropped else ""
    print(
        f"{out}: {sum(report.class_counts.values())} samples ({counts}), {report.events:,} events from "
        f"{report.batches} simulated recordings{dropped}"
    )


@dataset_app.command("info")
def info(
    file: Path = typer.Argument(..., help="An object data-set file (.h5).", show_default=False),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    sample: int = typer.Option(
        None, "--sample", help="Describe this one sample instead of the file.", show_default=False
    ),
):
    """Samples, class counts, ROI, sensor, events per sample and the generator's metadata of a data-set file."""
    d = describe_dataset(file) if sample is None else describe_sample(file, sample)
    if as_json:
        print(json.dumps(d))
    else:
        _print(d, str(file) if sample is None else f"{file} sample {sample}")


@dataset_app.command("split")
def split(
    file: Path = typer.Argument(..., help="The data-set file to split.", show_default=False),
    train: float = typer.Option(0.8, "--train", help="Share of each class in the training part."),
    val: float = typer.Option(
        0.1, "--val", help="Share of each class in the validation part; the test part gets the rest."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the shuffle within each class."),
    out_dir: Path = typer.Option(
        None, "--out-dir", help="Folder of the part files (default: beside FILE).", show_default=False
    ),
    compression: str = typer.Option("gzip", "--compression", help="gzip, lzf or none."),
):
    """Stratified, seeded split into <stem>.train.h5, <stem>.val.h5, <stem>.test.h5 and a <stem>.split.json manifest."""
    from evsort.datasets.objects_h5 import ObjectDataset, ObjectDatasetWriter
    from evsort.datasets.splits import stratified_split

    test = 1.0 - train - val
    if min(train, val) < 0 or test < -1e-9:
        raise ConfigError(f"--train {train} and --val {val} must be non-negative and add up to at most 1")
    test = max(test, 0.0)
    out_dir = out_dir or file.parent
    if not out_dir.is_dir():
        raise FormatError(out_dir, "output folder does not exist")
    stem = file.name[: -len(".h5")] if file.name.endswith(".h5") else file.stem
    names = ("train", "val", "test")
    with ObjectDataset(file) as ds:
        parts = stratified_split(ds.labels, (train, val, test), seed)
        manifest = {"source": str(file), "fractions": dict(zip(names, (train, val, test))), "seed": seed, "parts": {}}
        for name, rows in zip(names, parts):
            target = out_dir / f"{stem}.{name}.h5"
            if target.resolve() == file.resolve():
                raise ConfigError(f"{target}: would overwrite the input")
            gen = ds.generator
            gen["split"] = {"from": file.name, "part": name, "fractions": manifest["fractions"], "seed": seed}
            sub = ds.subset(rows)
            with ObjectDatasetWriter(
                target, ds.roi_size, ds.sensor_size, class_names=ds.class_names, generator=gen, compression=compression
            ) as w:
                for s in sub:
                    w.append(s)
            counts = {k if k is not None else "(unlabelled)": v for k, v in sub.class_counts().items()}
            manifest["parts"][name] = {
                "file": target.name,
                "samples": len(sub),
                "class_counts": counts,
                "rows": rows.tolist(),
            }
            print(f"{target}: {len(sub)} samples ({', '.join(f'{k} {v}' for k, v in counts.items())})")
    (out_dir / f"{stem}.split.json").write_text(json.dumps(manifest) + "\n")


@dataset_app.command("cut")
def cut(
    files: list[Path] = typer.Argument(
        ..., help="Recordings with ground truth beside them (rec.aedat4 + rec.truth.json).", show_default=False
    ),
    out: Path = typer.Option(..., "--out", "-o", help="The .h5 file to write."),
    roi: int = typer.Option(
        None, "--roi", help="ROI side in pixels (default: the truth's roi_size).", show_default=False
    ),
    truth: Path = typer.Option(
        None, "--truth", help="Ground-truth file (one recording only; default: <rec>.truth.json).", show_default=False
    ),
    span: str = typer.Option("in_view", "--span", help="in_view or fully_visible (see dataset make)."),
    append: bool = typer.Option(False, "--append", help="Append to an existing data set instead of replacing it."),
    format: str = typer.Option(
        None, "--format", "-f", help="Read the recordings as this format instead of detecting it.", show_default=False
    ),
):
    """Cut the ground-truth objects out of recorded files (e.g. from `evsort simulate`) into a labelled data set."""
    from evsort.datasets.cropping import crop_objects
    from evsort.datasets.objects_h5 import ObjectDatasetWriter
    from evsort.datasets.synthetic import load_truth, truth_path_for
    from evsort.inspection.io import open_recording

    if truth is not None and len(files) > 1:
        raise ConfigError(
            "--truth names the ground truth of one recording; with several, keep each <rec>.truth.json beside its "
            "recording"
        )
    writer = None
    total = 0
    try:
        for rec in files:
            t = load_truth(truth if truth is not None else truth_path_for(rec))
            size = roi if roi is not None else t.get("roi_size")
            if size is None:
                raise ConfigError(f"{rec}: the ground truth names no roi_size; give --roi")
            with open_recording(rec, format) as reader:
                if writer is None:
                    classes = t.get("classes")
                    writer = ObjectDatasetWriter(
                        out,
                        int(size),
                        (reader.width, reader.height),
                        class_names=classes,
                        mode="a" if append else "w",
                        generator={"builder": "evsort dataset cut", "span": span, "truth_params": t.get("params", {})},
                    )
                n = 0
                for sample in crop_objects(reader.chunks(), t, int(size), source=str(rec), span=span, min_events=1):
                    writer.append(sample)
                    n += 1
            total += n
            print(f"{rec}: {n} objects", file=sys.stderr)
    finally:
        if writer is not None:
            writer.close()
    print(f"wrote {total} samples to {out}")


def _bench_samples(n_samples: int, events_per_sample: int, seed: int = 0):
    from evsort.inspection.events import Events, Frames
    from evsort.inspection.objects import ObjectSample

    rng = np.random.default_rng(seed)
    protos = []
    for i in range(8):
        k = events_per_sample
        t = np.sort(rng.integers(0, 60_000, k)) + i * 1_000_000
        ev = Events(
            t, rng.integers(0, 60, k), rng.integers(0, 60, k), rng.choice(np.array([-1, 1], np.int8), k), 60, 60
        )
        fr = Frames(
            np.array([t[0], t[0] + 40_000]), rng.integers(0, 256, (2, 60, 60), dtype=np.uint8), np.array([5_000, 5_000])
        )
        protos.append(
            ObjectSample(
                i,
                60,
                ev,
                int(t[0]),
                int(t[-1]),
                rng.normal(size=(60, 5)),
                frames=fr,
                label=f"rings_{i % 4}",
                source="bench",
            )
        )
    return [protos[i % len(protos)] for i in range(n_samples)]


def bench_dataset(
    samples: int = typer.Option(500, "--samples", "-n", help="Samples written and read."),
    events: int = typer.Option(20_000, "--events", help="Events per sample."),
    repeat: int = typer.Option(3, "--repeat", help="Best of this many runs."),
    as_json: bool = typer.Option(False, "--json", help="Print the rows as JSON."),
):
    """Object data-set file: write, sequential read and random-access read (gzip and lzf)."""
    import tempfile

    from evsort.datasets.objects_h5 import ObjectDataset, ObjectDatasetWriter

    from ..bench.rows import BenchRow, best_of, emit

    data = _bench_samples(samples, events)
    total = samples * events
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for comp in ("gzip", "lzf"):
            path = Path(tmp) / f"bench_{comp}.h5"

            def write():
                with ObjectDatasetWriter(path, 60, (346, 260), compression=comp) as w:
                    for s in data:
                        w.append(s)
                return total

            n, sec = best_of(write, repeat)
            size = path.stat().st_size
            rows.append(BenchRow(f"dataset write ({comp})", "evsort", n, sec, extra={"bytes_per_event": size / n}))

            def read_all():
                with ObjectDataset(path) as ds:
                    return sum(s.n_events for b in ds.iter_batches(256) for s in b)

            n, sec = best_of(read_all, repeat)
            rows.append(BenchRow(f"dataset sequential read ({comp})", "evsort", n, sec))
            order = np.random.default_rng(1).permutation(samples)[: min(samples, 200)]

            def read_random():
                with ObjectDataset(path) as ds:
                    return sum(ds[int(i)].n_events for i in order)

            n, sec = best_of(read_random, repeat)
            rows.append(
                BenchRow(
                    f"dataset random read ({comp})", "evsort", n, sec, extra={"ms_per_sample": 1e3 * sec / len(order)}
                )
            )
    emit(rows, as_json, title="object data-set file")


def register(app: typer.Typer) -> None:
    from . import main

    app.add_typer(dataset_app, name="dataset")
    main.bench_app.command("dataset")(bench_dataset)
