"""``evsort warmup``: its tasks are real command lines, and after it a fresh process compiles nothing."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from evsort.app import warmup
from evsort.app.cli import main as cli_main
from evsort.inspection import presets


def test_every_task_runs_commands_of_the_cli_on_files_that_exist(tmp_path):
    assert set(warmup.TASKS) >= {"info", "filter", "track", "convert", "simulate", "demo"}
    for name, task in warmup.TASKS.items():
        assert set(task.after) <= set(warmup.TASKS) - {name}, name
        runs = task.commands(tmp_path)
        if name == "gui" and importlib.util.find_spec("PySide6") is None:
            assert runs == []  # no desktop program installed: nothing to warm
            continue
        assert runs, name
        for argv in runs:
            # a command that runs kernels (info starts numba itself, for the files it reads the compiled way)
            assert argv[0] in cli_main.KERNEL_COMMANDS | {"info"}, (name, argv)
            if "--config" in argv:
                assert argv[argv.index("--config") + 1] in presets.names(), argv
            for word in argv[1:]:
                if word.endswith((".aedat4", ".json")) and not word.startswith(str(tmp_path)):
                    assert Path(word).is_file(), (name, word)  # inputs: the bundled demo recordings


def _parse(cli, argv: list[str]) -> None:
    """Parse ``evsort ARGV`` as the CLI would, without running it (raises on an unknown option or a bad value)."""
    cmd, i = cli, 0
    while hasattr(cmd, "commands"):  # a group: the next word names the sub-command
        cmd, i = cmd.commands[argv[i]], i + 1
    cmd.make_context(cmd.name, list(argv[i:]))


def test_every_task_command_line_parses(tmp_path):
    import typer.main

    cli = typer.main.get_command(cli_main.build())
    for name, task in warmup.TASKS.items():
        for argv in task.commands(tmp_path):
            for word in argv:
                if word.startswith(str(tmp_path)) and Path(word).suffix:  # files a task makes before reading them
                    Path(word).touch()
            _parse(cli, argv)


def test_convert_task_covers_every_writer(tmp_path):
    from evsort.inspection.io import WRITERS

    runs = warmup.TASKS["convert"].commands(tmp_path)
    written = {argv[argv.index("--format") + 1]: argv[2] for argv in runs if argv[0] == "convert"}
    read = {argv[1] for argv in runs if argv[0] == "info"}
    assert set(written) == set(WRITERS) and set(written.values()) == read


_COUNT = """
import json, sys
from evsort.app.warmup import compilations
print(json.dumps(compilations(sys.argv[1:])))
"""


def _env(cache: Path) -> dict:
    """The environment of a child whose kernel cache is ``cache/numba`` (evsort's import here set NUMBA_CACHE_DIR)."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    return {**env, "EVSORT_CACHE_DIR": str(cache)}


def _cli(args, cache: Path, timeout=1800):
    return subprocess.run([sys.executable, "-m", "evsort.app", *args], capture_output=True, text=True,
                          env=_env(cache), timeout=timeout)


def _compilations(args, cache: Path) -> int:
    """How many kernels ``evsort ARGS`` compiles in a fresh process."""
    out = subprocess.run([sys.executable, "-c", _COUNT, *args], capture_output=True, text=True, env=_env(cache),
                         timeout=900)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_unknown_task_is_one_error_line(tmp_path):
    res = _cli(["warmup", "--only", "nosuch"], tmp_path, timeout=120)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines()[-1] == (
        f"evsort: error: unknown warm-up task 'nosuch' (tasks: {', '.join(warmup.TASKS)})"
    )


@pytest.mark.slow
def test_after_warmup_a_fresh_process_compiles_nothing(tmp_path):
    """Two tasks warmed in parallel workers (the cache-write lock), then checked by fresh processes."""
    cache = tmp_path / "cache"
    res = _cli(["warmup", "--only", "info", "--only", "simulate", "--jobs", "2", "--json"], cache)
    assert res.returncode == 0, res.stderr
    rows = {r["task"]: r for r in map(json.loads, res.stdout.splitlines())}
    assert set(rows) == {"info", "simulate"} and all(r["compiled"] > 0 and r["error"] is None for r in rows.values())
    assert len(list((cache / "numba").rglob("*.nbi"))) >= 10  # numba's index files, in the cache folder given
    assert _compilations(["info", "--repair", str(warmup.CONVEYOR)], cache) == 0  # a later command loads all
    res = _cli(["warmup", "--only", "info", "--only", "simulate", "--check", "--json"], cache)
    assert res.returncode == 0, res.stderr
    assert [json.loads(line)["compiled"] for line in res.stdout.splitlines()] == [0, 0]


@pytest.mark.slow
def test_compilations_counts_what_an_empty_cache_compiles_and_a_warm_one_does_not(tmp_path):
    """In fresh processes: the first ``evsort info`` on a tiny text recording compiles, the second loads."""
    rec = tmp_path / "tiny.txt"
    rec.write_text("".join(f"{0.001 * i:.6f} {i % 7} {i % 5} {i % 2}\n" for i in range(50)))
    first = _compilations(["info", str(rec)], tmp_path / "cache")
    second = _compilations(["info", str(rec)], tmp_path / "cache")
    assert first > 0 and second == 0
