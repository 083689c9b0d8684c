"""``evsort bench e2e``: a whole ``evsort filter`` process against dv-processing's, side by side.

The task: read a dense DAVIS346 conveyor recording (AEDAT4), drop background
activity with the spatio-temporal correlation filter of k = 1 (dv-processing's
``BackgroundActivityNoiseFilter`` rule), write the kept events as AEDAT4 (LZ4,
both writers' default). Both sides run as whole processes from a cold start —
interpreter, imports, numba's kernel cache, reading, filtering, compressing and
writing all count:

* evsort: ``evsort filter IN OUT --config conveyor --set stc.k=1 --set stc.dt_us=DT-1 -q``
  (the preset's hot-pixel stage, without a mask, drops nothing; evsort's window is
  inclusive, dv-processing's is not, so ``DT - 1`` makes the same decisions);
* dv-processing: :data:`DV_SCRIPT`, ``io.MonoCameraRecording`` →
  ``noise.BackgroundActivityNoiseFilter`` → ``io.MonoCameraWriter``.

Each side runs once unmeasured first (the operating system's file cache, Python's
bytecode and numba's kernel cache are then warm, as on a machine in use), then
``repeat`` times, the two alternating (evsort first in even pairs, dv-processing
first in odd ones) so that a change of the machine's load hits both. Wall time
is measured around the process, CPU time and peak resident memory come from the
kernel's accounting of the finished child (``wait4``). A row gives the median
wall time; ``x_dv`` is dv-processing's median over evsort's (above 1: evsort is
faster).

Two more rows, measured in the same alternation, are the floors: ``evsort (imports only)``
starts the process as ``evsort filter`` does (numba's quick start, the command line, the
readers and writers, the filter stages) and stops; ``dv-processing (import only)`` imports
dv_processing. A whole run minus its floor is its work (read, filter, write); the floors
show how much of the gap is start-up (``docs/benchmarks.md``).

The input is made by ``evsort simulate`` (conveyor scene with a high-contrast
belt texture: 16 beans, 8.2 M events in 1.44 s) unless ``--input`` names a file;
it is kept in the user's cache folder for the next run.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Optional

import typer

#: What ``evsort simulate`` makes when no input is given (8,210,924 events in 1.437 s).
SIMULATE_ARGS = (
    "--scene", "conveyor", "--objects", "16", "--seed", "1", "--param", "belt_contrast=0.15", "--no-frames",
)
TASK = "read+stc k=1+write aedat4"

#: The peer: dv-processing's whole process (a script of its own, run as ``python -c``).
DV_SCRIPT = r'''
import sys
from datetime import timedelta

import dv_processing as dv

src, dst, dt_us = sys.argv[1], sys.argv[2], int(sys.argv[3])
recording = dv.io.MonoCameraRecording(src)
resolution = recording.getEventResolution()
noise = dv.noise.BackgroundActivityNoiseFilter(resolution, timedelta(microseconds=dt_us))
config = dv.io.MonoCameraWriter.EventOnlyConfig(recording.getCameraName(), resolution)
writer = dv.io.MonoCameraWriter(dst, config)
n_in = n_out = 0
while recording.isRunning():
    events = recording.getNextEventBatch()
    if events is None:
        break
    noise.accept(events)
    kept = noise.generateEvents()
    n_in += len(events)
    n_out += len(kept)
    writer.writeEvents(kept)
del writer  # closes the file (writes the data table)
print(n_in, n_out)
'''


#: What ``evsort filter`` imports before its first event (the floor of its whole process).
EVSORT_IMPORTS = (
    "from evsort.inspection.numba_start import quick_start; quick_start(); "
    "import evsort.app.cli.main, evsort.app.cli.pipeline_cli, evsort.inspection.io, evsort.inspection.runner, "
    "evsort.inspection.io.background, evsort.plugins.filters.noise, evsort.plugins.filters.hot_pixels"
)


def default_input(progress: Callable[[str], None] = lambda s: None) -> Path:
    """The simulated recording in the user's cache folder, made by ``evsort simulate`` when missing."""
    from evsort.inspection.user_dirs import user_cache_dir

    base = user_cache_dir() / "bench"
    path = base / ("e2e_conveyor_" + "_".join(a.lstrip("-").replace("=", "") for a in SIMULATE_ARGS[1:]) + ".aedat4")
    if path.exists():
        return path
    base.mkdir(parents=True, exist_ok=True)
    progress(f"simulating the input with evsort simulate {' '.join(SIMULATE_ARGS)} (once; kept in {base})")
    tmp = path.with_suffix(".part.aedat4")
    subprocess.run([*_evsort_command(), "simulate", *SIMULATE_ARGS, "--out", str(tmp), "--quiet"], check=True,
                   env=_child_env(), stdout=subprocess.DEVNULL)
    tmp.replace(path)
    truth = tmp.with_name(tmp.name.replace(".aedat4", ".truth.json"))
    truth.unlink(missing_ok=True)
    return path


def _evsort_command() -> list[str]:
    """How a user starts evsort: the installed ``evsort`` script beside this interpreter, else ``python -m``."""
    script = Path(sys.executable).with_name("evsort")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", "evsort.app"]


def _child_env() -> dict:
    env = dict(os.environ)
    # as an installed program runs: its bytecode compiled once and kept (the unmeasured first run writes it)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env.setdefault("EVSORT_NO_PROGRESS", "1")
    return env


#: Starts the measured program and reports its resources. The program's peak memory is its own only when
#: its parent is small: a child started by a large process (this one, with numba loaded) inherits that
#: process's peak through the vfork/exec the kernel counts it across.
_LAUNCHER = r"""
import json, os, sys, time
report, cmd = sys.argv[1], sys.argv[2:]
t0 = time.perf_counter()
pid = os.posix_spawn(cmd[0], cmd, os.environ)
_, status, use = os.wait4(pid, 0)
wall = time.perf_counter() - t0
with open(report, "w") as f:
    json.dump({"wall": wall, "cpu": use.ru_utime + use.ru_stime, "peak_kib": use.ru_maxrss}, f)
sys.exit(os.waitstatus_to_exitcode(status))
"""


def _measure(cmd: list[str], env: dict) -> dict:
    """Run ``cmd`` to the end: wall seconds, CPU seconds and peak resident MiB of that process alone."""
    with tempfile.TemporaryDirectory(prefix="evsort-bench-run-") as tmp:
        report = Path(tmp) / "report.json"
        with open(Path(tmp) / "out", "w+b") as out:
            done = subprocess.run([sys.executable, "-S", "-c", _LAUNCHER, str(report), *cmd], stdout=out,
                                  stderr=subprocess.STDOUT, env=env, check=False)
            out.seek(0)
            text = out.read().decode(errors="replace")
        if done.returncode != 0 or not report.exists():
            raise RuntimeError(f"{' '.join(cmd[:2])} ... failed (exit {done.returncode}): {text.strip()[-500:]}")
        r = json.loads(report.read_text())
    return {"wall": r["wall"], "cpu": r["cpu"], "peak_mib": r["peak_kib"] / 1024, "stdout": text}


def e2e_rows(src: Path, *, repeat: int = 5, dt_us: int = 500, peers: bool = True,
             progress: Callable[[str], None] = lambda s: None) -> list:
    """Time both whole processes on ``src`` (see the module docstring); one row per implementation."""
    from evsort.inspection.io import open_recording

    from .rows import BenchRow

    with open_recording(src) as reader:
        n_events = reader.info.event_count
        if n_events is None:
            n_events = sum(len(c.events) for c in reader.chunks())
    env = _child_env()
    tmp = tempfile.TemporaryDirectory(prefix="evsort-bench-e2e-")
    out_ev, out_dv = Path(tmp.name) / "evsort.aedat4", Path(tmp.name) / "dv.aedat4"
    sides = {"evsort": [*_evsort_command(), "filter", str(src), str(out_ev), "--config", "conveyor",
                        "--set", "stc.k=1", "--set", f"stc.dt_us={dt_us - 1}", "--quiet"]}
    if peers:
        try:
            import dv_processing  # noqa: F401
        except ImportError:
            progress("dv-processing is not installed: no peer row")
        else:
            sides["dv-processing"] = [sys.executable, "-c", DV_SCRIPT, str(src), str(out_dv), str(dt_us)]
    sides["evsort (imports only)"] = [sys.executable, "-c", EVSORT_IMPORTS]
    if "dv-processing" in sides:
        sides["dv-processing (import only)"] = [sys.executable, "-c", "import dv_processing"]
    runs: dict[str, list[dict]] = {k: [] for k in sides}
    kept: dict[str, int] = {}
    kept_settled: dict[str, int] = {}
    try:
        for name, cmd in sides.items():
            progress(f"{name}: a first run, not measured")
            _measure(cmd, env)
        names = list(sides)
        for i in range(repeat):
            for name in names if i % 2 == 0 else names[::-1]:
                r = _measure(sides[name], env)
                runs[name].append(r)
                progress(f"{name} run {i + 1}/{repeat}: {r['wall']:.3f} s wall, {r['cpu']:.3f} s CPU, "
                         f"{r['peak_mib']:.0f} MiB")
        with open_recording(src) as reader:
            settled_us = int(next(reader.chunks()).events.t[0]) + dt_us
        for name, path in (("evsort", out_ev), ("dv-processing", out_dv)):
            if name in sides:
                kept[name], kept_settled[name] = _kept_events(path, settled_us)
    finally:
        tmp.cleanup()
    rows = []
    for name, rs in runs.items():
        wall = statistics.median(r["wall"] for r in rs)
        rows.append(BenchRow(TASK, name, n_events, wall, extra={
            "peak_mib": round(max(r["peak_mib"] for r in rs), 1),
            "cpu_s": round(statistics.median(r["cpu"] for r in rs), 3),
            "wall_min_s": round(min(r["wall"] for r in rs), 3),
            "wall_max_s": round(max(r["wall"] for r in rs), 3),
            "runs": len(rs),
            "events_out": kept.get(name),
            "events_out_after_dt": kept_settled.get(name),
        }))
    if "dv-processing" in runs:
        dv_wall = next(r.seconds for r in rows if r.implementation == "dv-processing")
        for r in rows:
            r.extra["x_dv"] = round(dv_wall / r.seconds, 3)
    return rows


def _kept_events(path: Path, settled_us: int) -> tuple[int, int]:
    """Events in a filtered file: all of them, and those from ``settled_us`` on.

    dv-processing's timestamp map starts at t = 0, so in the first ``dt`` µs of a
    recording every event with a neighbour looks supported to it (evsort's map
    starts empty; ``tests/plugins/filters/test_stc.py``). From one ``dt`` after the
    first event on the two rules decide alike, so the second count must agree.
    """
    import numpy as np

    from evsort.inspection.io import open_recording

    total = settled = 0
    with open_recording(path) as reader:
        for chunk in reader.chunks():
            t = chunk.events.t
            total += len(t)
            settled += len(t) - int(np.searchsorted(t, settled_us))
    return total, settled


def register(app: typer.Typer) -> None:
    from ..cli import main

    @main.bench_app.command("e2e")
    def bench_e2e(
        input: Optional[Path] = typer.Option(
            None, "--input", "-i", help="AEDAT4 recording to filter (default: simulated, kept in the user cache)."
        ),
        repeat: int = typer.Option(5, "--repeat", min=1, help="Measured runs of each side (median)."),
        dt_us: int = typer.Option(500, "--dt-us", min=2, help="dv-processing's window; evsort runs with dt_us - 1."),
        no_peers: bool = typer.Option(False, "--no-peers", help="Skip dv-processing."),
        as_json: bool = typer.Option(False, "--json", help="Print rows as JSON."),
    ):
        """Whole process read AEDAT4 -> STC k=1 -> write AEDAT4: evsort filter next to dv-processing."""
        import sys

        from evsort.inspection.errors import FormatError

        from .rows import emit

        say = (lambda s: print(s, file=sys.stderr, flush=True)) if not as_json else (lambda s: None)
        src = input if input is not None else default_input(say)
        if not src.is_file():
            raise FormatError(src, "no such file")
        emit(e2e_rows(src, repeat=repeat, dt_us=dt_us, peers=not no_peers, progress=say), as_json,
             title=f"evsort bench e2e ({src.name})")
