"""The `trajbench` command line: thin commands that wire the library together.

Each command lives in its own module under :mod:`trajbench.cli.commands` and registers
itself with :func:`register`; this file only assembles them and turns a
:class:`~trajbench.core.errors.TrajbenchError` into a one-line message and exit code 2.
"""

from __future__ import annotations

import importlib
import sys

import typer
from rich.console import Console
from rich.text import Text

from trajbench.core.errors import TrajbenchError
from trajbench.core.io import printable

COMMAND_MODULES = (
    "synth",
    "convert",
    "inspect",
    "params",
    "train",
    "evaluate",
    "export",
    "score",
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
    importlib.import_module(f"trajbench.cli.commands.{_name}").register(_app)


def print_error(message: str) -> None:
    """``error: <message>`` on stderr; the message is plain text, never Rich markup.

    User text (paths such as ``x[/old]`` or ``[red]``, values such as ``[nan, 1.5]``)
    must come out exactly as it is, so it is printed as a :class:`rich.text.Text`; its
    control characters (terminal escape sequences from the input) are escaped.
    """
    line = Text("error: ", style="bold red")
    line.append(printable(message))
    Console(stderr=True).print(line, highlight=False, soft_wrap=True)


def os_error_message(error: OSError) -> str:
    """One line for an operating-system error: ``<file>: <reason>``."""
    reason = error.strerror or str(error)
    names = [str(n) for n in (error.filename, error.filename2) if n is not None]
    return f"{' -> '.join(names)}: {reason}" if names else reason


def app() -> None:
    """Entry point: run the typer app, reporting user and OS errors without a traceback.

    A :class:`~trajbench.core.errors.TrajbenchError` or an :class:`OSError` (an output path
    that is a file, a read-only folder, a full disk or a file-size limit) prints one
    line and exits with code 2.
    """
    try:
        _app()
    except TrajbenchError as error:
        print_error(str(error))
        sys.exit(2)
    except OSError as error:
        print_error(os_error_message(error))
        sys.exit(2)


if __name__ == "__main__":
    app()
