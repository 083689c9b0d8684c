"""``evsort bench startup``: how long the listing and inspection commands take as whole processes.

Rows (task ``startup``, one per command; ``seconds`` = median wall time):

* the floors a command cannot go under: a bare interpreter, ``import numpy``,
  ``import typer``, ``import numba`` (what every kernel command pays before its work);
* ``evsort --help``, ``evsort plugins list`` (from the listing cache the first,
  unmeasured run fills), ``evsort info`` on the bundled free-fall demo (a clean
  AEDAT4 file: the numba-free path) and ``evsort info --repair`` on it (the
  compiled readers, the path a file of another format or a damaged one takes; on a
  clean file it prints the same).

Every command runs once unmeasured (bytecode, listing cache, kernel cache and the
operating system's file cache warm, as on a machine in use), then ``repeat``
rounds, the commands in turn and the order reversed every other round, so that a
change of the machine's load hits all of them. CPU time and peak memory come from
the finished child (``wait4``, see :mod:`.e2e`). Goals: ``--help`` and
``plugins list`` ≤ 0.25 s, ``info`` on the demo ≤ 0.5 s.
"""

from __future__ import annotations

import statistics
import sys
from collections.abc import Callable

import typer


def commands() -> dict[str, list[str]]:
    """What is measured: name -> command line."""
    from evsort.datasets import demo

    from .e2e import _evsort_command

    py, evsort, rec = sys.executable, _evsort_command(), str(demo.path("freefall"))
    return {
        "python (bare interpreter)": [py, "-c", "pass"],
        "python -c 'import numpy'": [py, "-c", "import numpy"],
        "python -c 'import typer'": [py, "-c", "import typer"],
        "python -c 'import numba'": [py, "-c", "import numba"],
        "evsort --help": [*evsort, "--help"],
        "evsort plugins list": [*evsort, "plugins", "list"],
        "evsort info demo": [*evsort, "info", "-q", rec],
        "evsort info --repair demo (compiled readers)": [*evsort, "info", "-q", "--repair", rec],
    }


def startup_rows(repeat: int = 5, progress: Callable[[str], None] = lambda s: None) -> list:
    """Median wall, CPU and peak memory of each command (see the module docstring)."""
    from .e2e import _child_env, _measure
    from .rows import BenchRow

    env = _child_env()
    cmds = commands()
    for name, cmd in cmds.items():
        progress(f"{name}: a first run, not measured")
        _measure(cmd, env)
    runs: dict[str, list[dict]] = {k: [] for k in cmds}
    names = list(cmds)
    for i in range(repeat):
        for name in names if i % 2 == 0 else names[::-1]:
            runs[name].append(_measure(cmds[name], env))
        progress(f"round {i + 1}/{repeat} done")
    rows = []
    for name, rs in runs.items():
        rows.append(BenchRow("startup", name, 0, statistics.median(r["wall"] for r in rs), extra={
            "cpu_s": round(statistics.median(r["cpu"] for r in rs), 3),
            "wall_min_s": round(min(r["wall"] for r in rs), 3),
            "wall_max_s": round(max(r["wall"] for r in rs), 3),
            "peak_mib": round(max(r["peak_mib"] for r in rs), 1),
            "runs": len(rs),
        }))
    return rows


def register(app: typer.Typer) -> None:
    from ..cli import main

    @main.bench_app.command("startup")
    def bench_startup(
        repeat: int = typer.Option(5, "--repeat", min=1, help="Measured rounds (median)."),
        as_json: bool = typer.Option(False, "--json", help="Print rows as JSON."),
    ):
        """Whole-process time of --help, plugins list and info on the demo, beside the import floors."""
        from .rows import emit

        say = (lambda s: print(s, file=sys.stderr, flush=True)) if not as_json else (lambda s: None)
        emit(startup_rows(repeat, say), as_json, title="evsort bench startup (whole processes)")
