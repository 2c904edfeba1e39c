"""The `trajbench` command line: thin commands that wire the library together.

Each command lives in its own module under :mod:`trajbench.commands` and registers
itself with :func:`register`; this file only assembles them and turns a
:class:`~trajbench.errors.TrajbenchError` into a one-line message and exit code 2.
"""

from __future__ import annotations

import importlib
import sys

import typer
from rich.console import Console

from trajbench.errors import TrajbenchError

COMMAND_MODULES = (
    "synth",
    "convert",
    "inspect",
    "params",
    "train",
    "evaluate",
    "ablate",
    "fewshot",
    "plot",
    "regress",
    "demo",
)

_app = typer.Typer(
    name="trajbench",
    help="Trajectory prediction toolkit and benchmark harness around Traj-LLM.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

for _name in COMMAND_MODULES:
    importlib.import_module(f"trajbench.commands.{_name}").register(_app)


def app() -> None:
    """Entry point: run the typer app, reporting user errors without a traceback."""
    try:
        _app()
    except TrajbenchError as error:
        Console(stderr=True).print(f"[bold red]error:[/] {error}", highlight=False, soft_wrap=True)
        sys.exit(2)


if __name__ == "__main__":
    app()
