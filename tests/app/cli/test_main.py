"""The command table: lazy loading lists every command without importing it, and agrees with the modules."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import typer
import typer.main
from packaging.version import Version

from evsort.app.cli import main as cli_main


def _registered() -> dict[str, str]:
    """Every command and bench command the modules register, with its one-line help."""
    cli = typer.main.get_command(cli_main.build())
    import click

    ctx = click.Context(cli)
    out = {}
    for name in cli.list_commands(ctx):
        cmd = cli.get_command(ctx, name)
        out[name] = cmd.get_short_help_str(limit=10_000)
        if name == "bench":
            for sub in cmd.list_commands(ctx):
                out[f"bench {sub}"] = cmd.get_command(ctx, sub).get_short_help_str(limit=10_000)
    return out


def test_the_table_lists_exactly_what_the_modules_register():
    table = {name: text for name, (_, text) in cli_main.COMMANDS.items()}
    table.update({f"bench {name}": text for name, (_, text) in cli_main.BENCH.items()})
    assert _registered() == table


def test_each_command_is_registered_by_the_modules_the_table_names():
    for name, (modules, _) in cli_main.COMMANDS.items():
        if name == "bench":
            continue
        registered = set()
        for m in modules:
            probe = typer.Typer()
            saved = cli_main.bench_app
            cli_main.bench_app = typer.Typer()
            try:
                __import__(m, fromlist=["register"]).register(probe)
            finally:
                cli_main.bench_app = saved
            registered |= {c.name for c in probe.registered_commands} | {g.name for g in probe.registered_groups}
        assert name in registered, (name, modules)


def _child(code: str, env: dict | None = None) -> dict:
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**os.environ, **(env or {})})
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


_PROBE = """
import contextlib, io, json, sys
from evsort.app.cli.main import main
with contextlib.redirect_stdout(io.StringIO()) as out:
    rc = main({argv!r})
print(json.dumps({{"rc": rc, "out": out.getvalue(), "numba": "numba" in sys.modules,
                  "pydantic": "pydantic" in sys.modules,
                  "plugins": sorted(m for m in sys.modules if m.startswith("evsort.plugins"))}}))
"""


def test_help_imports_no_kernel_and_no_plugin():
    for argv in (["--help"], ["bench", "--help"], ["--version"]):
        got = _child(_PROBE.format(argv=argv))
        assert got["rc"] == 0 and got["out"]
        assert not got["numba"] and got["plugins"] == [], argv
    got = _child(_PROBE.format(argv=["--help"]))
    for name in cli_main.COMMANDS:
        assert name in got["out"]


def test_plugins_list_reads_its_cache_on_the_second_run(tmp_path):
    env = {"EVSORT_CACHE_DIR": str(tmp_path)}
    first = _child(_PROBE.format(argv=["plugins", "list", "--json"]), env)
    assert first["numba"] and list((tmp_path / "stages").glob("*.json"))
    second = _child(_PROBE.format(argv=["plugins", "list", "--json"]), env)
    assert not second["numba"] and second["plugins"] == []
    if Version(typer.__version__) < Version("0.29"):  # 0.29 builds every option's parser with pydantic
        assert not second["pydantic"]
    assert json.loads(second["out"]) == json.loads(first["out"])
    assert {"stc", "meanshift", "hot_pixels"} <= {d["name"] for d in json.loads(second["out"])}


def test_an_unknown_command_is_a_usage_error_without_loading_anything(capsys):
    assert cli_main.main(["trak"]) == 2
    assert "No such command 'trak'" in capsys.readouterr().err
