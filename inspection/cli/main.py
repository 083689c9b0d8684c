"""Entry point of the ``evsort`` command.

Every user mistake raises an :class:`~evsort.inspection.errors.EvsortError`;
:func:`main` prints it as one line on stderr and exits with code 2 — no traceback.
Set ``EVSORT_DEBUG=1`` to see the traceback anyway.
"""

from __future__ import annotations

import os
import sys
from importlib import import_module

import typer

from evsort.inspection import __version__
from evsort.inspection.errors import EvsortError

app = typer.Typer(
    name="evsort",
    help="Event-camera visual inspection and sorting.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

#: Sub-command groups; each module defines ``register(app)``.
bench_app = typer.Typer(help="Measure speed against peer libraries (rows: task, implementation, events, seconds, mev_per_s).", no_args_is_help=True)
app.add_typer(bench_app, name="bench")

COMMAND_MODULES: tuple[str, ...] = (
    "info",
    "convert",
    "bench_readers",
    "track_cli",
    "demo",
    "bench_tracking",
    "pipeline_cli",
    "dataset_extract",
    "dataset_cli",
    "calibrate",
    "bench_filters",
    "simulate",
    "gui_cli",
)


def _version(value: bool):
    if value:
        print(f"evsort {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version.")):
    pass


_built = False


def build() -> typer.Typer:
    """Register every command module once (main() may run many times in one process, e.g. in tests)."""
    global _built
    if not _built:
        for name in COMMAND_MODULES:
            import_module(f"evsort.inspection.cli.{name}").register(app)
        _built = True
    return app


def fail(message: str, code: int = 2) -> "typer.Exit":
    """Print ``evsort: error: message`` on stderr and return an Exit to raise."""
    print(f"evsort: error: {message}", file=sys.stderr)
    return typer.Exit(code)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; return its exit code."""
    cli = build()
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
            from typer import _click as click  # typer >= 0.22 raises its vendored click's exceptions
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
