"""Entry point of the ``evsort`` command.

Every user mistake raises an :class:`~evsort.inspection.errors.EvsortError`;
:func:`main` prints it as one line on stderr and exits with code 2 — no traceback.
Set ``EVSORT_DEBUG=1`` to see the traceback anyway.
"""

from __future__ import annotations

import os
import sys
from importlib import import_module

# click's plain help instead of typer's rich panels: rich's formatter costs ~0.2 s of a 0.25 s start-up
# budget for `evsort --help`. TYPER_USE_RICH=1 brings the panels back.
os.environ.setdefault("TYPER_USE_RICH", "0")

import typer  # noqa: E402

from evsort.inspection import __version__
from evsort.inspection.errors import EvsortError


def _root_app() -> typer.Typer:
    return typer.Typer(
        name="evsort",
        help="Event-camera visual inspection and sorting.",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
        context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 120},
    )


BENCH_HELP = "Measure speed against peer libraries (rows: task, implementation, events, seconds, mev_per_s)."

#: The commands: name -> (modules that register it, one line of help). A command's module is imported only
#: when that command runs, so ``evsort --help`` lists them from here without importing numba or any stage;
#: each module defines ``register(app)``. tests/app/cli/test_main.py checks this table against the modules.
COMMANDS: dict[str, tuple[tuple[str, ...], str]] = {
    "info": (
        ("evsort.app.cli.info",),
        "Format, sensor size, duration, event count, ON/OFF balance, event rates, other streams and metadata of "
        "each file.",
    ),
    "convert": (("evsort.app.cli.convert",), "Convert a recording to another format, streamed chunk by chunk."),
    "track": (
        ("evsort.app.cli.track_cli",),
        "Track objects in FILE and list them (id, times, fully-visible span, events).",
    ),
    "demo": (
        ("evsort.app.cli.demo",),
        "Sort the objects of the bundled demo recordings with the bundled models; score, report, GUI command.",
    ),
    "classify": (
        ("evsort.app.cli.sorting_cli",),
        "Classify and sort every object in recordings; one row per object, committed per recording.",
    ),
    "score-sorting": (
        ("evsort.app.cli.sorting_cli",),
        "Score sorting results against ground truth: correct, wrongly ejected, missed, late, purity, yield, "
        "eject-time error.",
    ),
    "run": (
        ("evsort.app.cli.sorting_cli",),
        "Sort a live network stream (or a file) in real time, writing every decision to the sinks as it is made.",
    ),
    "filter": (
        ("evsort.app.cli.pipeline_cli",),
        "Run a pipeline's filter stages over a recording and write the filtered events.",
    ),
    "simulate": (
        ("evsort.app.cli.simulate",),
        "Simulate a DVS/DAVIS recording of free-falling painted balls or beans on a conveyor, with ground truth.",
    ),
    "gui": (
        ("evsort.app.cli.gui_cli",),
        "The desktop program: play a recording through a pipeline, inspect and label objects.",
    ),
    "view": (
        ("evsort.app.cli.gui_cli",),
        "Run a pipeline over a recording and show it in rerun: events, frames, ROI boxes, tracks, rates.",
    ),
    "plugins": (("evsort.app.cli.pipeline_cli",), "Pipeline stages installed (built-in and third-party)."),
    "config": (("evsort.app.cli.pipeline_cli",), "Pipeline presets and files."),
    "dataset": (
        ("evsort.app.cli.dataset_cli", "evsort.app.cli.dataset_extract"),
        "Labelled object data sets: build from the synthetic scenes, describe, split.",
    ),
    "render": (
        ("evsort.app.cli.render",),
        "Draw a labelled grid of object samples in one representation (and the CBW contrast curve).",
    ),
    "calibrate": (("evsort.app.cli.calibrate",), "Learn per-camera calibration files (hot-pixel masks)."),
    "train": (
        ("evsort.app.cli.classify_cli",),
        "Train a classifier on a data set's training split; report its test accuracy; write the model file.",
    ),
    "evaluate": (
        ("evsort.app.cli.classify_cli",),
        "Accuracy, per-class precision/recall and the confusion matrix of a model on a data set.",
    ),
    "experiment": (
        ("evsort.app.cli.classify_cli",),
        "Run the paper's Table 1 or 2 on data sets; write a markdown table (paper vs ours), JSON and PNGs.",
    ),
    "warmup": (
        ("evsort.app.cli.warmup_cli",),
        "Compile every kernel the commands run into the user's kernel cache (setup.sh runs this once).",
    ),
    "bench": ((), BENCH_HELP),
}

#: Commands that run numba kernels: their process starts numba with
#: :func:`evsort.inspection.numba_start.quick_start` before the command's modules load (cached kernels load
#: in ~0.2 CPU s instead of ~0.85 s). Benchmarks are left out: they time kernels, not start-up. ``info``
#: starts numba itself, only for a file that needs the compiled readers (a clean AEDAT4 file does not).
KERNEL_COMMANDS = frozenset({
    "convert", "track", "demo", "classify", "run", "filter", "simulate", "gui", "view", "dataset",
    "render", "calibrate", "train", "evaluate", "experiment",
})

#: ``evsort bench NAME``: the same, for the benchmarks.
BENCH: dict[str, tuple[tuple[str, ...], str]] = {
    "readers": (
        ("evsort.app.bench.readers_cli",),
        "ns/event of evsort's readers per format next to dv-processing, expelliarmus and faery; memory on a 10× "
        "longer file.",
    ),
    "tracking": (
        ("evsort.app.bench.tracking_cli",),
        "Tracker throughput and quality (recall, precision, centre RMS, identity switches) on simulated scenes.",
    ),
    "memory": (
        ("evsort.app.bench.memory_cli",),
        "Peak memory of the commands that find objects, on a recording and on one with 10× the objects.",
    ),
    "runner": (
        ("evsort.app.cli.pipeline_cli",),
        "Per-packet cost of the pipeline runner with no-op stages (plain, counts, --perf), and of packet cutting.",
    ),
    "dataset": (
        ("evsort.app.cli.dataset_cli",),
        "Object data-set file: write, sequential read and random-access read (gzip and lzf).",
    ),
    "filters": (
        ("evsort.app.bench.filters_cli",),
        "Filter throughput on a simulated 346x260 conveyor recording, next to dv-processing.",
    ),
    "representations": (
        ("evsort.app.bench.representations",),
        "CBW and every representation per object sample (ms/sample), next to tonic's HATS, voxel grid, time "
        "surface and frame.",
    ),
    "denoise-roc": (
        ("evsort.app.bench.filters_cli",),
        "ROC of the STC filter: TPR/FPR over dt and k at known noise rates (CSV + PNG).",
    ),
    "simulate": (
        ("evsort.app.cli.simulate",),
        "Simulator throughput: wall time and objects per second to render recordings of N objects (events kept "
        "in memory, not written).",
    ),
    "e2e": (
        ("evsort.app.bench.e2e",),
        "Whole process read AEDAT4 -> STC k=1 -> write AEDAT4: evsort filter next to dv-processing.",
    ),
    "startup": (
        ("evsort.app.bench.startup",),
        "Whole-process time of --help, plugins list and info on the demo, beside the import floors.",
    ),
    "classifiers": (
        ("evsort.app.bench.classifiers_cli",),
        "Per-object inference on one core (window + representation + classifier) of each classifier method.",
    ),
    "training": (
        ("evsort.app.bench.training_cli",),
        "CPU time of one training step of each torch classifier on one core: input, forward, backward + step.",
    ),
    "pipeline": (
        ("evsort.app.bench.sorting_cli",),
        "Whole-pipeline figures (HATS + SVM): real-time factor, processing latency, eject-time error, memory, Dask.",
    ),
    "gui": (
        ("evsort.app.cli.gui_cli",),
        "Event-loop stalls of the window while it plays a recording at RATE events/s (max and 95th percentile, ms).",
    ),
}


def _version(value: bool):
    if value:
        print(f"evsort {__version__}")
        raise typer.Exit()


def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
):
    pass


app = _root_app()
app.callback()(_root)
#: Sub-command group the benchmark modules register into (``main.bench_app.command(...)``).
bench_app = typer.Typer(help=BENCH_HELP, no_args_is_help=True)
app.add_typer(bench_app, name="bench")
_loaded: set[str] = set()


def load(modules) -> typer.Typer:
    """Register the command modules not registered yet (main() may run many times in one process)."""
    for name in modules:
        if name not in _loaded:
            import_module(name).register(app)
            _loaded.add(name)
    return app


def build() -> typer.Typer:
    """The whole command line, every module registered (for documentation and tests)."""
    load(m for mods, _ in (*COMMANDS.values(), *BENCH.values()) for m in mods)
    return app


def _placeholder() -> None:
    """Stands for a command in a listing; never runs (a command that runs is loaded first)."""


def _listing(bench: bool) -> typer.Typer:
    """An app whose commands carry only their help, to print a listing (or a usage error) without imports."""
    listing = _root_app()
    listing.callback()(_root)
    group = typer.Typer(help=BENCH_HELP, no_args_is_help=True) if bench else listing
    for name, (_, text) in (BENCH if bench else COMMANDS).items():
        if bench or name != "bench":
            group.command(name, help=text, short_help=text)(_placeholder)
    if bench:
        listing.add_typer(group, name="bench")
    else:
        listing.add_typer(typer.Typer(help=BENCH_HELP, no_args_is_help=True), name="bench")
    return listing


def _for(argv: list[str]) -> typer.Typer:
    """The app that can run ``argv``: the command's own modules loaded, or a listing."""
    words = [a for a in argv if not a.startswith("-")]
    command = words[0] if words else None
    if command == "bench":
        sub = words[1] if len(words) > 1 else None
        return load(BENCH[sub][0]) if sub in BENCH else _listing(bench=True)
    if command in COMMANDS:
        if command in KERNEL_COMMANDS and not {"-h", "--help"} & set(argv):
            from evsort.inspection.numba_start import quick_start

            quick_start()
        return load(COMMANDS[command][0])
    return _listing(bench=False)


def fail(message: str, code: int = 2) -> "typer.Exit":
    """Print ``evsort: error: message`` on stderr and return an Exit to raise."""
    print(f"evsort: error: {message}", file=sys.stderr)
    return typer.Exit(code)


#: The arguments of the command running now (commands that record how their output was made read them).
current_argv: list[str] = []


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; return its exit code."""
    global current_argv
    if argv is None:
        argv = sys.argv[1:]
    current_argv = list(argv)
    cli = _for(list(argv))
    try:
        # without standalone mode click returns (not raises) a typer.Exit's code
        rc = cli(args=argv, standalone_mode=False, prog_name="evsort")
        if isinstance(rc, int):
            return rc
    except EvsortError as e:
        if os.environ.get("EVSORT_DEBUG"):
            raise
        print(f"evsort: error: {e}", file=sys.stderr)
        return e.exit_code
    except typer.Exit as e:
        return e.exit_code
    except KeyboardInterrupt:
        print("evsort: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # click usage errors and friends
        try:
            from typer import (
                _click as click,  # typer >= 0.22 raises its vendored click's exceptions
            )
        except ImportError:
            import click

        if isinstance(e, getattr(typer, "Abort", ())) or type(e).__name__ == "Abort":
            print("evsort: aborted", file=sys.stderr)
            return 1
        if isinstance(e, click.ClickException):
            e.show()
            return 2
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main())
