"""``evsort bench memory``: peak memory of the commands that find objects, on a recording and one with 10× the objects.

Each command runs in a fresh interpreter (:func:`command_memory`): it runs once on
the short recording (imports, numba kernels, caches), then the process's peak
resident set is reset (``/proc/self/clear_refs``) and the command runs on the
measured recording. The figure is how far the resident set's peak rose above
its size just before that run. A command whose memory does not grow with the
recording's length shows the same figure for 1× and 10× the objects; one that
keeps every object's events shows ~10×.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from evsort.inspection.errors import ConfigError

if TYPE_CHECKING:  # the objects store imports Qt; only the type checker reads it here
    from evsort.app.gui.objects_panel import ObjectStore

__all__ = ["command_memory", "make_recordings", "memory_rows", "gui_bytes_per_object", "COMMANDS"]

_CHILD = r"""
import json, os, sys

def status_bytes(key):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key):
                return int(line.split()[1]) * 1024
    raise OSError(key)

warm, args, out = json.loads(sys.argv[1]), json.loads(sys.argv[2]), sys.argv[3]
mode, chunk = sys.argv[4], int(sys.argv[5])
if chunk:
    # readers stream in chunks of at most `chunk` events, so a short recording already
    # reaches the readers' steady state and only what the command keeps can differ
    from evsort.inspection import io
    from evsort.inspection.io.base import READERS
    for cls in READERS.values():
        kw = cls.__init__.__kwdefaults__
        if kw and "chunk_events" in kw:
            kw["chunk_events"] = chunk
    # and HDF5 files keep a small chunk cache (default 1 MiB per data set, filled only by a file long enough)
    import h5py

    class SmallCacheFile(h5py.File):
        def __init__(self, *a, **kw):
            kw.setdefault("rdcc_nbytes", 64 << 10)
            super().__init__(*a, **kw)

    h5py.File = SmallCacheFile
    # (the evsort HDF5 reader asks for a larger cache by name: one that holds a chunk of every column)
    from evsort.inspection.io import evsort_hdf5
    evsort_hdf5.READ_CACHE_BYTES = 64 << 10
    # and the rerun logger waits for the SDK's writer after 1 MiB instead of 8 (what it may hold queued)
    from evsort.inspection import rerun_log
    rerun_log.RerunLogger.__init__.__kwdefaults__["flush_bytes"] = 1 << 20
if mode == "gui":
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from evsort.app.gui.objects_panel import fill_store_headless as run
else:
    from evsort.app.cli.main import main as run
rc = run(warm)
if rc:
    sys.exit(f"warm-up run failed with exit code {rc}")
with open("/proc/self/clear_refs", "w") as f:  # resets VmHWM to the current resident set
    f.write("5")
base = status_bytes("VmRSS:")
rc = run(args)
if rc:
    sys.exit(f"measured run failed with exit code {rc}")
peak = status_bytes("VmHWM:")
with open(out, "w") as f:
    json.dump({"base": base, "peak": peak, "rss_growth": max(0, peak - base)}, f)
"""


def command_memory(args: list[str], warm: list[str] | None = None, *, gui: bool = False, chunk_events: int = 0,
                   timeout_s: float = 900):
    """Run ``evsort ARGS`` in a fresh interpreter after ``evsort WARM`` once; return its memory (bytes).

    Returns a dict with ``base`` (resident set before the measured run), ``peak``
    (its high-water mark during the run) and ``rss_growth`` (``peak - base``).
    ``gui=True`` runs :func:`evsort.app.gui.objects_panel.fill_store_headless` instead
    of the CLI (``args`` are its arguments). ``chunk_events`` > 0 makes the readers that
    take that option read chunks of at most that many events (their default is
    ``MAX_CHUNK_EVENTS``, 1 Mi events: a recording shorter than that is one chunk, so
    its chunk, and the memory, grows with its length up to there), and gives HDF5 files
    a 64 KiB chunk cache per data set instead of 1 MiB (which a short file does not
    fill, so it too grows with the length up to there). Linux only (``/proc``).
    """
    if not Path("/proc/self/clear_refs").exists():
        raise ConfigError("memory measurement needs Linux's /proc/self/clear_refs")
    with tempfile.TemporaryDirectory(prefix="evsort-mem-") as tmp:
        out = Path(tmp) / "mem.json"
        cmd = [sys.executable, "-c", _CHILD, json.dumps(list(warm or args)), json.dumps(list(args)), str(out)]
        cmd += ["gui" if gui else "cli", str(int(chunk_events))]
        env = dict(os.environ)
        # a fixed mmap threshold: glibc otherwise raises it as large arrays are freed, after which they come
        # from the heap, whose fragments stay resident and add noise that grows with the run's length
        env.setdefault("MALLOC_MMAP_THRESHOLD_", str(128 << 10))
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
        if res.returncode != 0 or not out.exists():
            tail = (res.stderr.strip() or res.stdout.strip()).splitlines()
            raise RuntimeError(tail[-1] if tail else f"exit code {res.returncode}")
        return json.loads(out.read_text())


def make_recordings(folder: Path, objects: int, *, scene: str = "freefall", width: int = 128, height: int = 96,
                    seed: int = 1) -> tuple[Path, Path]:
    """``evsort simulate`` a recording of ``objects`` and one of ``10 × objects`` (no frames, little noise).

    Objects follow each other at a fixed gap long enough that no two are in view at
    once: how many objects live together is then the same in both recordings, and so
    is the tracker's working state; only what a command keeps of finished objects differs.
    """
    import contextlib
    import io

    from evsort.app.cli.main import main

    out = []
    for k, n in ((1, objects), (10, 10 * objects)):
        path = folder / f"{scene}_{n}.h5"
        if not path.exists():
            with contextlib.redirect_stdout(io.StringIO()):  # simulate's summary line
                rc = main(["simulate", "-s", scene, "-n", str(n), "--seed", str(seed + k), "-o", str(path),
                           "--no-frames", "-q", "--noise-hz", "0.05", "--hot-pixels", "0", "--width", str(width),
                           "--height", str(height), "-p", "min_gap_ms=160", "-p", "mean_gap_ms=1", "--json"])
            if rc:
                raise RuntimeError(f"evsort simulate failed with exit code {rc}")
        out.append(path)
    return out[0], out[1]


def _truth(path: Path) -> Path:
    return path.with_name(path.name.split(".")[0] + ".truth.json")


def _track(rec: Path, tmp: Path, config: str) -> list[str]:
    return ["track", str(rec), "-c", config, "--truth", str(_truth(rec)), "-o", str(tmp / "tracks.jsonl"), "--json"]


def _extract(rec: Path, tmp: Path, config: str) -> list[str]:
    return ["dataset", "extract", str(rec), "-c", config, "--truth", str(_truth(rec)), "-o", str(tmp / "objects.h5")]


def _view(rec: Path, tmp: Path, config: str) -> list[str]:
    return ["view", str(rec), "-c", config, "--rerun", "--save", str(tmp / "run.rrd")]


def _model(config: str) -> str:
    from evsort.datasets import demo

    return str(demo.model_path(config))


def _classify(rec: Path, tmp: Path, config: str) -> list[str]:
    return ["classify", str(rec), "-c", config, "--model", _model(config), "--out", str(tmp / "results.csv"), "--json"]


def _run(rec: Path, tmp: Path, config: str) -> list[str]:
    return ["run", "--source", str(rec), "-c", config, "--model", _model(config), "--sink", str(tmp / "live.csv")]


#: The GUI store's event budget in the measurement: below the short recording's events, so that both runs
#: fill it (the budget is a fixed amount, 2 Mi events by default; what is measured is what grows beyond it).
GUI_BUDGET_EVENTS = 20_000


def _gui(rec: Path, tmp: Path, config: str) -> list[str]:
    return [str(rec), config, str(GUI_BUDGET_EVENTS)]


#: The measured commands: name -> (arguments for a recording, scratch folder and config; runs the GUI's store).
COMMANDS = {
    "track": (_track, False),
    "dataset extract": (_extract, False),
    "view --rerun": (_view, False),
    "gui objects": (_gui, True),
    "classify": (_classify, False),
    "run": (_run, False),
}


#: Reader chunk size of the measurements: well below the short recording's length.
CHUNK_EVENTS = 1 << 15


def measure(name: str, small: Path, big: Path, config: str = "freefall", chunk_events: int = CHUNK_EVENTS):
    """Memory of command ``name`` (a key of :data:`COMMANDS`) on ``small`` and on ``big``: two dicts."""
    make_args, gui = COMMANDS[name]
    with tempfile.TemporaryDirectory(prefix="evsort-mem-") as tmp:
        t = Path(tmp)
        # each warm-up runs the measured input itself: a longer recording reaches code paths (and numba
        # specialisations) the short one does not, and compiling them inside the measured run would count
        # LLVM's memory (~25 MiB seen with an empty kernel cache) as the command's
        small_args, big_args = make_args(small, t, config), make_args(big, t, config)
        a = command_memory(small_args, small_args, gui=gui, chunk_events=chunk_events)
        b = command_memory(big_args, big_args, gui=gui, chunk_events=chunk_events)
    return a, b


def gui_bytes_per_object(recording: Path, config: str = "freefall") -> float:
    """Bytes the GUI's objects store keeps per object of ``recording`` beside held events (tracemalloc).

    The pipeline runs over the recording first; then every sample it handed on goes
    into a store with an event budget of 0 (it holds the newest sample only), and what
    the store allocated and kept is divided by the objects listed.
    """
    from evsort.app.gui.objects_panel import ObjectStore
    from evsort.inspection.io import open_recording
    from evsort.inspection.pipeline import Pipeline
    from evsort.inspection.runner import Runner

    samples = []
    with open_recording(recording) as reader:
        for res in Runner(Pipeline.load(config)).run(reader):
            samples.extend(res.samples)
    if not samples:
        return float("nan")
    ObjectStore(max_events=0).add(samples[0])  # thumbnail kernels compiled outside the measurement
    return store_bytes_per_object(samples)[0]


def store_bytes_per_object(samples) -> tuple[float, ObjectStore]:
    """Bytes a fresh objects store with an event budget of 0 allocates and keeps per object of ``samples``
    (tracemalloc), and the store."""
    import tracemalloc

    from evsort.app.gui.objects_panel import ObjectStore

    store = ObjectStore(max_events=0)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for sample in samples:
            store.add(sample)
        kept = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    return kept / len(store), store


def memory_rows(folder: Path, objects: int, names=None, config: str = "freefall") -> list:
    """One row per command: ``task = memory <command>``, peaks on 1× and 10× the objects."""
    from .rows import BenchRow

    small, big = make_recordings(folder, objects)
    rows = []
    for name in names or COMMANDS:
        a, b = measure(name, small, big, config)
        extra = {}
        if name == "gui objects":
            extra = {f"bytes_per_object_{k}": round(gui_bytes_per_object(rec, config)) for k, rec in
                     (("1x", small), ("10x", big))}
        rows.append(
            BenchRow(
                f"memory {name}",
                "evsort",
                0,
                0.0,
                extra={
                    **extra,
                    "objects": f"{objects}→{10 * objects}",
                    "growth_1x_MiB": round(a["rss_growth"] / 2**20, 1),
                    "growth_10x_MiB": round(b["rss_growth"] / 2**20, 1),
                    "peak_1x_MiB": round(a["peak"] / 2**20, 1),
                    "peak_10x_MiB": round(b["peak"] / 2**20, 1),
                    "peak_x10": round(b["peak"] / a["peak"], 3) if a["peak"] else float("nan"),
                },
            )
        )
    return rows


def bench_memory(
    objects: int = typer.Option(3, "--objects", "-n", help="Objects in the shorter recording (the other has 10×)."),
    command: list[str] = typer.Option(
        None, "--command", help=f"Measure only these ({', '.join(COMMANDS)}); repeatable."
    ),
    config: str = typer.Option("freefall", "--config", "-c", help="Pipeline preset or TOML with a tracker."),
    as_json: bool = typer.Option(False, "--json", help="Print the rows as one JSON list."),
):
    """Peak memory of the commands that find objects, on a recording and on one with 10× the objects."""
    from .rows import emit

    if objects <= 0:
        raise ConfigError("--objects must be positive")
    unknown = [c for c in command or () if c not in COMMANDS]
    if unknown:
        raise ConfigError(f"unknown command {unknown[0]!r} (one of: {', '.join(COMMANDS)})")
    with tempfile.TemporaryDirectory(prefix="evsort-bench-mem-") as tmp:
        rows = memory_rows(Path(tmp), objects, command or None, config)
    emit(rows, as_json, title="Peak memory, 1× and 10× the objects")


def register(app: typer.Typer) -> None:
    from ..cli import main

    main.bench_app.command("memory")(bench_memory)
