"""``evsort warmup``: compile every kernel the commands run, once, into the user's kernel cache.

``packaging/setup.sh`` runs it after installing, so that a user's first ``evsort info``,
``filter`` or ``track`` loads compiled kernels instead of spending half a minute or more
compiling them. See :mod:`evsort.app.warmup` (the API a bundle build calls).
"""

from __future__ import annotations

import json
import sys
from typing import List, Optional

import typer


def _line(done: int, total: int, result, running: list[str]) -> None:
    state = f"failed: {result.error}" if result.error else f"{result.compiled} kernels compiled"
    tail = f" (running: {', '.join(running)})" if running else ""
    print(f"warmup [{done}/{total}] {result.name}: {state}, {result.wall_s:.0f} s{tail}", file=sys.stderr, flush=True)


def warmup(
    only: Optional[List[str]] = typer.Option(None, "--only", help="Run only this task (repeatable; see --list)."),
    jobs: Optional[int] = typer.Option(None, "--jobs", "-j", min=1, help="Worker processes (default: CPU count)."),
    check: bool = typer.Option(
        False, "--check", help="Run the tasks again, one at a time, and fail when any still compiles a kernel."
    ),
    list_tasks: bool = typer.Option(False, "--list", help="List the tasks and exit."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object per task on stdout."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress lines."),
):
    """Compile every kernel the commands run into the user's kernel cache (setup.sh runs this once)."""
    from evsort.app import warmup as w
    from evsort.inspection.user_dirs import user_cache_dir

    if list_tasks:
        for name, task in w.TASKS.items():
            print(f"{name:<10} {task.help}")
        return
    progress = None if quiet else _line
    if not quiet:
        import os

        where = os.environ.get("NUMBA_CACHE_DIR") or user_cache_dir() / "numba"
        print(f"warmup: compiling evsort's kernels into {where} (once per install; minutes)", file=sys.stderr)
    results = w.check(only, progress=progress) if check else w.warm_up(only, jobs=jobs, progress=progress)
    if as_json:
        for r in results:
            print(json.dumps({"task": r.name, "compiled": r.compiled, "wall_s": round(r.wall_s, 2),
                              "cpu_s": round(r.cpu_s, 2), "error": r.error}))
    failed = [r for r in results if r.error]
    compiled = sum(r.compiled for r in results)
    if not quiet:
        wall = max((r.wall_s for r in results), default=0.0)
        print(f"warmup: {len(results) - len(failed)}/{len(results)} tasks, {compiled} kernels compiled"
              f" (longest task {wall:.0f} s)", file=sys.stderr)
    if failed:
        raise typer.Exit(1)
    if check and compiled:
        print(f"warmup --check: {compiled} kernels were not in the cache", file=sys.stderr)
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("warmup")(warmup)
