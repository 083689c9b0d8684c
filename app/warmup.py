"""Compile the kernels the commands run into the user's kernel cache, once, after installing.

A command's first run in an empty kernel cache compiles its numba kernels: 30–130 s on a
2-core machine (``evsort info`` ~35 s, ``evsort filter`` ~45 s, ``evsort track`` ~130 s).
:func:`warm_up` pays that at install time instead: it runs each :data:`TASKS` entry — real
commands on the bundled demo recordings and on small files made from them — in worker
processes, which compile and store the kernels where numba's cache already lives
(``<user cache>/evsort/numba``, see :mod:`evsort.inspection.user_dirs`). Later runs of the
same commands load machine code instead of compiling (a few ms a kernel).

API (``packaging/setup.sh`` and bundle builds use it through ``evsort warmup``):

* :data:`TASKS` — name → :class:`Task` (the commands one worker runs, in order).
* :func:`warm_up` ``(names=None, jobs=None, progress=None) -> list[TaskResult]`` — run the
  tasks, ``jobs`` at a time, each in a fresh process; ``progress(done, total, result, running)``
  is called after each task.
* :func:`check` ``(names=None, progress=None) -> list[TaskResult]`` — run them again, one after
  another, and count what still compiles (0 everywhere once the cache is warm).
* :func:`compilations` ``(argv) -> int`` — run one command line in this process and count the
  kernels numba compiled for it.

What "compiled" counts: the compilations a command asked numba for (``numba:compile``
events at the outermost level; a kernel's callees compile inside it and are not counted
again). A kernel loaded from the cache fires no such event.

Workers writing the cache at the same time would race in numba's index file (two new
signatures of one kernel can take the same data file name); each worker therefore holds an
exclusive lock on ``<cache>/.warmup.lock`` while numba writes an entry. Without ``fcntl``
(Windows) the tasks run one at a time.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

__all__ = ["TASKS", "Task", "TaskResult", "check", "compilations", "warm_up"]

_DEMO = Path(__file__).resolve().parents[1] / "datasets" / "demo"
FREEFALL = _DEMO / "freefall_demo.aedat4"
CONVEYOR = _DEMO / "conveyor_demo.aedat4"


def _info(scratch: Path) -> list[list[str]]:
    # a clean AEDAT4 file is described without kernels; --repair takes the compiled reader and statistics (what
    # every other format, a damaged file and a file over info.PLAIN_MAX_BYTES use, and filter/track read with)
    return [["info", str(FREEFALL), str(CONVEYOR)], ["info", "--json", "--repair", str(FREEFALL), str(CONVEYOR)]]


def _filter(scratch: Path) -> list[list[str]]:
    return [
        ["filter", str(rec), str(scratch / f"filtered_{name}.aedat4"), "--config", name, "--quiet"]
        for name, rec in (("conveyor", CONVEYOR), ("freefall", FREEFALL))
    ]


def _track(scratch: Path) -> list[list[str]]:
    return [
        ["track", str(rec), "--config", name, "--out", str(scratch / f"{name}.jsonl"),
         "--truth", str(rec.with_suffix(".truth.json"))]
        for name, rec in (("freefall", FREEFALL), ("conveyor", CONVEYOR))
    ]


def _convert(scratch: Path) -> list[list[str]]:
    """The demo written in every format there is a writer for, then read back by ``info``."""
    from evsort.inspection.io import WRITERS

    runs = []
    for name, cls in sorted(WRITERS.items()):
        out = scratch / f"demo_{name}{cls.extensions[0] if cls.extensions else '.bin'}"
        runs.append(["convert", str(FREEFALL), str(out), "--format", name, "--to-s", "0.05", "--quiet"])
        runs.append(["info", str(out)])  # detected, as a user runs it (a writer's name need not be a reader's)
    return runs


def _simulate(scratch: Path) -> list[list[str]]:
    return [
        ["simulate", "--scene", scene, "--objects", "1", "--out", str(scratch / f"sim_{scene}.aedat4"), "--quiet"]
        for scene in ("freefall", "conveyor")
    ]


def _calibrate(scratch: Path) -> list[list[str]]:
    return [["calibrate", "hot-pixels", str(CONVEYOR), "--to-s", "0.2", "--out", str(scratch / "mask.json")]]


def _demo(scratch: Path) -> list[list[str]]:
    return [["demo", "--out-dir", str(scratch / "demo")]]


def _gui(scratch: Path) -> list[list[str]]:
    """The desktop program's frame kernels (events, time surface, recency): headless screenshots of the demo."""
    import importlib.util

    if importlib.util.find_spec("PySide6") is None:  # the gui extra: without it there is no desktop program to warm
        return []
    os.environ["QT_QPA_PLATFORM"] = "offscreen"  # no window, whatever display the user has
    return [["gui", str(FREEFALL), "--screenshot", str(scratch / f"gui_{view}.png"), "--at-ms", "150", "--view", view,
             "--size", "640x480"] for view in ("events", "time_surface", "recency")]


@dataclass(frozen=True)
class Task:
    """The command lines one worker runs, in order, on files it makes in its scratch folder."""

    commands: Callable[[Path], list[list[str]]]
    help: str
    #: tasks whose kernels this one also runs: it starts after them, so it loads those instead of compiling twice
    after: tuple[str, ...] = ()


#: The warm-up: every kernel command of the CLI on the bundled recordings (names are what ``--only`` takes).
TASKS: dict[str, Task] = {
    "info": Task(_info, "evsort info: the AEDAT4 reader and the recording statistics"),
    "simulate": Task(_simulate, "evsort simulate: both synthetic scenes, written as AEDAT4"),
    "filter": Task(_filter, "evsort filter with the conveyor and freefall presets", after=("info",)),
    "track": Task(_track, "evsort track with both presets, scored against the ground truth", after=("info",)),
    "convert": Task(_convert, "evsort convert to every writable format, and info on each", after=("info",)),
    "calibrate": Task(_calibrate, "evsort calibrate hot-pixels", after=("info",)),
    "demo": Task(_demo, "evsort demo: filters, tracker, HATS + SVM, sorter on both scenes", after=("filter", "track")),
    "gui": Task(_gui, "evsort gui: the frame kernels of the desktop program (when it is installed)",
                after=("filter", "track")),
}


@dataclass
class TaskResult:
    """What one task did: kernels compiled, wall and CPU seconds, the first error (None: all ran)."""

    name: str
    compiled: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    error: str | None = None
    commands: list[str] = field(default_factory=list)


class _CompileCounter:
    """Counts outermost ``numba:compile`` events (a compilation a command asked for)."""

    def __init__(self):
        from numba.core import event

        class Listener(event.Listener):
            def __init__(self, owner):
                self.owner, self.depth = owner, 0

            def on_start(self, ev):
                self.depth += 1

            def on_end(self, ev):
                self.depth -= 1
                if self.depth == 0:
                    self.owner.count += 1

        self.count = 0
        self._event = event
        self._listener = Listener(self)

    def __enter__(self):
        self._event.register("numba:compile", self._listener)
        return self

    def __exit__(self, *exc):
        self._event.unregister("numba:compile", self._listener)


def compilations(argv: Sequence[str]) -> int:
    """Run ``evsort ARGV`` in this process (output discarded) and return how many kernels it compiled.

    Raises
    ------
    RuntimeError
        The command exited with a non-zero code.
    """
    from evsort.app.cli.main import main

    with _CompileCounter() as counter:
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main(list(argv))
    if rc:
        last = (err.getvalue().strip().splitlines() or ["no message"])[-1]
        raise RuntimeError(f"evsort {' '.join(argv)}: exit {rc}: {last}")
    return counter.count


_LOCK_NAME = ".warmup.lock"


def _lock_cache_writes() -> bool:
    """Make numba's cache writes in this process exclusive among warm-up workers (see the module docstring)."""
    try:
        import fcntl

        from numba.core import caching, config
    except ImportError:
        return False
    save = caching.IndexDataCacheFile.save
    lock_path = Path(config.CACHE_DIR or os.environ["NUMBA_CACHE_DIR"]) / _LOCK_NAME
    lock_path.parent.mkdir(parents=True, exist_ok=True)

    def locked_save(self, key, data):
        with open(lock_path, "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                return save(self, key, data)  # reloads the index under the lock, so no entry is lost
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)

    caching.IndexDataCacheFile.save = locked_save  # type: ignore[method-assign]  # (the patch is the point)
    return True


def _run_task(name: str, lock: bool) -> TaskResult:
    """A worker process: run one task's commands and count what they compiled."""
    os.environ.setdefault("EVSORT_NO_PROGRESS", "1")
    import evsort.inspection  # noqa: F401  (points numba at the user cache folder before numba is imported)

    if lock:
        _lock_cache_writes()
    result = TaskResult(name)
    wall, cpu = time.perf_counter(), time.process_time()
    with tempfile.TemporaryDirectory(prefix=f"evsort-warmup-{name}-") as scratch:
        for argv in TASKS[name].commands(Path(scratch)):
            result.commands.append(" ".join(argv))
            try:
                result.compiled += compilations(argv)
            except Exception as e:  # a task that fails still leaves what it compiled; the others go on
                result.error = str(e)
                break
    result.wall_s, result.cpu_s = time.perf_counter() - wall, time.process_time() - cpu
    return result


def _names(names: Sequence[str] | None) -> list[str]:
    if names is None:
        return list(TASKS)
    unknown = [n for n in names if n not in TASKS]
    if unknown:
        from evsort.inspection.errors import ConfigError

        raise ConfigError(f"unknown warm-up task {unknown[0]!r} (tasks: {', '.join(TASKS)})")
    return list(dict.fromkeys(names))


Progress = Callable[[int, int, TaskResult, list[str]], None]


def warm_up(names: Sequence[str] | None = None, jobs: int | None = None,
            progress: Progress | None = None) -> list[TaskResult]:
    """Run the warm-up tasks ``names`` (default: all), ``jobs`` processes at a time (default: the CPU count).

    Each task runs in a fresh process, once the tasks it comes ``after`` (among ``names``)
    are done. Returns the results in the order the tasks finished.
    """
    import multiprocessing

    todo = _names(names)
    try:
        import fcntl  # noqa: F401
        lock = True
    except ImportError:
        lock, jobs = False, 1
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo) or 1))
    done: dict[str, TaskResult] = {}
    running: dict = {}
    ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: nothing compiled or loaded yet
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, max_tasks_per_child=1) as pool:
        while len(done) < len(todo):
            for name in todo:
                ready = all(d in done or d not in todo for d in TASKS[name].after)
                if name not in done and name not in running.values() and ready and len(running) < jobs:
                    running[pool.submit(_run_task, name, lock)] = name
            finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for fut in finished:
                name = running.pop(fut)
                try:
                    done[name] = fut.result()
                except Exception as e:  # the worker died (killed, out of memory)
                    done[name] = TaskResult(name, error=f"worker failed: {e}")
                if progress is not None:
                    progress(len(done), len(todo), done[name], sorted(running.values()))
    return list(done.values())


def check(names: Sequence[str] | None = None, progress: Progress | None = None) -> list[TaskResult]:
    """Run the tasks again, one at a time, each in a fresh process; ``compiled`` is what the cache lacked."""
    return warm_up(names, jobs=1, progress=progress)
