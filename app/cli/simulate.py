"""``evsort simulate``: write a synthetic inspection recording and its ground truth.

The recording goes through :func:`~evsort.inspection.io.open_writer` (format by
the output's extension; AEDAT4 carries the APS frames), the ground truth to
``<name>.truth.json`` beside it. Scene parameters are set with repeated
``--param KEY=VALUE`` (``VALUE`` a number or ``lo,hi`` for a range);
``--list-params`` shows them.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from evsort.inspection.errors import ConfigError


def _parse_params(items: list[str]) -> dict:
    from evsort.datasets.synthetic.params import parse_cli_value

    out = {}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--param expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip().replace("-", "_")] = parse_cli_value(v)
    return out


def _params_table(scene: str):
    from rich.table import Table

    from evsort.datasets.synthetic import get_scene

    cls = get_scene(scene)
    t = Table(title=f"{cls.name}: {cls.description}", title_justify="left")
    t.add_column("parameter", style="bold cyan")
    t.add_column("default")
    t.add_column("drawn")
    t.add_column("meaning")
    for name, s in cls.specs().items():
        d = s.default
        text = "all classes" if d is None else (f"{d[0]:g} … {d[1]:g}" if isinstance(d, tuple) else str(d))
        t.add_row(name, text, "per object" if s.per_object else "per recording", s.doc)
    return t


def simulate_cmd(
    scene: str = typer.Option(
        "freefall", "--scene", "-s", help="freefall (painted balls) or conveyor (beans on a belt)."
    ),
    objects: int = typer.Option(10, "--objects", "-n", min=0, help="Objects that pass the camera."),
    seed: int = typer.Option(0, "--seed", min=0, help="Same seed and options, same recording."),
    out: Path = typer.Option(
        None,
        "--out",
        "-o",
        help="Output recording; the format follows the extension (.aedat4 carries frames).",
        show_default=False,
    ),
    noise_hz: float = typer.Option(
        None, "--noise-hz", min=0.0, help="Background activity per pixel, Hz (default: drawn in 0.05-0.3)."
    ),
    hot_pixels: int = typer.Option(
        None, "--hot-pixels", min=0, help="Number of hot pixels (default: drawn in 0-4, 100-1500 Hz each)."
    ),
    no_frames: bool = typer.Option(False, "--no-frames", help="Do not render APS frames."),
    width: int = typer.Option(346, "--width", min=1, help="Sensor width."),
    height: int = typer.Option(260, "--height", min=1, help="Sensor height."),
    param: list[str] = typer.Option(
        None, "--param", "-p", help="Scene parameter KEY=VALUE (VALUE: number, or lo,hi for a range); repeatable."
    ),
    list_params: bool = typer.Option(False, "--list-params", help="List the scene's parameters and exit."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as one JSON object."),
):
    """Simulate a DVS/DAVIS recording of free-falling painted balls or beans on a conveyor, with ground truth."""
    from rich.console import Console

    from evsort.datasets.synthetic import simulate

    from ._reading import progress_enabled

    if list_params:
        Console().print(_params_table(scene))
        return
    if out is None:
        raise ConfigError("--out is required (e.g. --out rec.aedat4)")
    rec = simulate(scene, objects=objects, seed=seed, width=width, height=height, noise_hz=noise_hz,
                   hot_pixels=hot_pixels, frames=not no_frames, **_parse_params(param))
    show = progress_enabled(quiet)
    if show:
        from rich.progress import (
            BarColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        bar = Progress(
            TextColumn("[bold]simulating"),
            BarColumn(),
            TextColumn("{task.percentage:>5.1f}%"),
            TextColumn("{task.fields[sim]:.2f} / {task.fields[total_s]:.2f} s"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=True,
        )
        with bar:
            task = bar.add_task("sim", total=rec.duration_us, sim=0.0, total_s=rec.duration_us / 1e6)
            summary = rec.write(out, progress=lambda t, total: bar.update(task, completed=t, sim=t / 1e6))
    else:
        summary = rec.write(out)
    summary.update(scene=scene, objects=objects, seed=seed, duration_us=rec.duration_us,
                   labels={lab: sum(1 for o in rec.truth["objects"] if o["label"] == lab) for lab in rec.plan.labels})
    if as_json:
        sys.stdout.write(json.dumps(summary) + "\n")
    else:
        Console().print(f"wrote {summary['path']}: {summary['events']:,} events, {summary['frames']} frames, "
                        f"{rec.duration_us / 1e6:.3f} s, {objects} objects "
                        f"({', '.join(f'{k} {v}' for k, v in summary['labels'].items())}); truth in {summary['truth']}")


def _render_part(scene: str, objects: int, seed: int) -> tuple[int, float]:
    """Render one recording without writing it; return (events, CPU seconds)."""
    import time

    from evsort.datasets.synthetic import simulate

    c0 = time.process_time()
    n = sum(len(c.events) for c in simulate(scene, objects=objects, seed=seed).chunks())
    return n, time.process_time() - c0


def simulate_rows(scenes: list[str], objects: int, workers: int, seed: int = 1) -> list:
    """Bench rows: wall time to render ``objects`` objects per scene, split over ``workers`` processes."""
    import time
    from concurrent.futures import ProcessPoolExecutor

    from ..bench.rows import BenchRow

    _render_part(scenes[0], 1, seed)  # compile (or load) the kernels outside the timing
    rows = []
    parts = [objects // workers + (1 if k < objects % workers else 0) for k in range(workers)]
    for scene in scenes:
        t0 = time.perf_counter()
        if workers == 1:
            results = [_render_part(scene, objects, seed)]
        else:
            with ProcessPoolExecutor(workers) as pool:
                results = list(pool.map(_render_part, [scene] * workers, parts, [seed + k for k in range(workers)]))
        wall = time.perf_counter() - t0
        events = sum(r[0] for r in results)
        rows.append(BenchRow(f"simulate-{scene}", "evsort", events, wall,
                             extra={"objects": objects, "workers": workers, "objects_per_s": round(objects / wall, 2),
                                    "cpu_s": round(sum(r[1] for r in results), 2)}))
    return rows


def register(app: typer.Typer) -> None:
    from . import main

    app.command("simulate")(simulate_cmd)

    @main.bench_app.command("simulate")
    def bench_simulate(
        objects: int = typer.Option(100, "--objects", "-n", min=1, help="Objects per scene."),
        workers: int = typer.Option(
            1, "--workers", "-j", min=1, help="Processes (each renders its share of the objects)."
        ),
        scene: str = typer.Option(None, "--scene", help="Only this scene (default: both)."),
        as_json: bool = typer.Option(False, "--json", help="Print rows as JSON."),
    ):
        """Simulator throughput: wall time and objects per second to render recordings of N objects (events kept in
        memory, not written)."""
        from evsort.datasets.synthetic import SCENES, get_scene

        from ..bench.rows import emit

        scenes = [get_scene(scene).name] if scene else list(SCENES)
        emit(
            simulate_rows(scenes, objects, workers),
            as_json,
            title=f"simulator ({workers} process{'es' if workers > 1 else ''})",
        )
