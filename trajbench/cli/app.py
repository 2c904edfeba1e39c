"""The `trajbench` command line: thin commands that wire the library together.

Each command lives in its own module under :mod:`trajbench.cli.commands` and registers
itself with :func:`register`; this file only assembles them (at startup, only the
module of the command that runs: :func:`commands_needed`) and turns a
:class:`~trajbench.core.errors.TrajbenchError` into a one-line message and exit code 2.
"""

from __future__ import annotations

import functools
import importlib
import sys
from collections.abc import Sequence
from importlib import metadata
from typing import Any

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
    "tables",
    "plot",
    "curves",
    "regress",
    "demo",
)

# one example per command, shown under its --help (the data paths are the README's)
EXAMPLES = {
    "synth": "trajbench synth --out data/synthetic --scenes 20",
    "convert": "trajbench convert data/scenarionet-mini --source scenarionet "
    "--split-mode seeded --out shards/mini",
    "inspect": "trajbench inspect --shards shards/mini --out figures/inspect",
    "params": "trajbench params --preset tiny",
    "train": "trajbench train --shards shards/mini --out runs/tiny --preset tiny --steps 400 "
    "> runs/tiny.log 2>&1",
    "evaluate": "trajbench evaluate --run runs/tiny --split val --checkpoint last",
    "export": "trajbench export --run runs/tiny --split val --format nuscenes --out sub.json",
    "score": "trajbench score sub.json --shards shards/mini --split val",
    "ablate": "trajbench ablate --shards shards/mini --out results/ablation --k 5 --seeds 0 1 2 "
    "--steps 400 --model mypackage.model:build",
    "fewshot": "trajbench fewshot --shards shards/mini --out results/fewshot --k 5 --steps 400",
    "tables": "trajbench tables results/ablation --columns paper",
    "plot": "trajbench plot --run runs/tiny --out figures/run --samples 4 --checkpoint best",
    "curves": "trajbench curves runs/tiny runs/small --out figures/curves",
    "regress": "trajbench regress --quiet",
    "demo": "trajbench demo --out results/demo",
}


def _version() -> str:
    try:
        return metadata.version("trajbench")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def _show_version(value: bool) -> None:
    if value:
        typer.echo(f"trajbench {_version()}")
        raise typer.Exit()


def _new_app() -> typer.Typer:
    """The app with its --version and help, and no command yet."""
    new = typer.Typer(
        name="trajbench",
        help="Trajectory prediction toolkit and benchmark harness around Traj-LLM.",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
        # plain click help: wraps at the terminal's width with the flags in full, and the
        # metavars click derives (INTEGER, PATH, TEXT) instead of type tags
        rich_markup_mode=None,
    )

    @new.callback()
    def _main(
        version: bool = typer.Option(
            False,
            "--version",
            help="Print trajbench's version and exit.",
            callback=_show_version,
            is_eager=True,
        ),
    ) -> None:
        """Trajectory prediction toolkit and benchmark harness around Traj-LLM.

        Every command has --help with an example; docs/cli.md describes them all."""

    return new


def build_app(names: Sequence[str] = COMMAND_MODULES) -> typer.Typer:
    """The app with the commands ``names`` (modules of :mod:`trajbench.cli.commands`),
    each imported and registered here."""
    new = _new_app()
    for name in names:
        importlib.import_module(f"trajbench.cli.commands.{name}").register(new)
    return new


@functools.cache
def full_app() -> typer.Typer:
    """The app with every command (built once; ``trajbench.cli._app``)."""
    return build_app()


def __getattr__(name: str) -> Any:
    if name == "_app":  # the whole app, built on first use rather than at import
        return full_app()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def commands_needed(argv: Sequence[str]) -> tuple[str, ...]:
    """The command modules a command line needs: the command it names (its first word
    that is not an option) alone, none for ``--version`` alone, and otherwise every one
    (the top-level help lists them all; an unknown name gets click's own error)."""
    words = [arg for arg in argv if not arg.startswith("-")]
    if words and words[0] in COMMAND_MODULES:
        return (words[0],)
    if not words and "--version" in argv and not {"--help", "-h"} & set(argv):
        return ()
    return COMMAND_MODULES


def _no_type(ctx: Any) -> None:
    return None


def _tidy(command: Any) -> Any:
    """The click command with an example under each command's help and a metavar
    (``K...``) for every repeatable option instead of a type tag."""
    commands = getattr(command, "commands", {})
    for name, sub in commands.items():
        if name in EXAMPLES and not sub.epilog:
            sub.epilog = "Example:\n\n\b\n  " + EXAMPLES[name]
        for param in sub.params:
            kind = getattr(param, "param_type_name", "")
            if kind == "option" and getattr(param, "multiple", False) and param.metavar is None:
                param.metavar = param.name.upper().rstrip("S") + "..." if param.name else None
            if kind == "argument" and param.nargs != 1:  # RUN... says it: no <list[Path]>
                param.display_type_rich = _no_type
    return command


def command(names: Sequence[str] | None = None) -> Any:
    """The CLI as one click command (the typer app, tidied; typer's own click): every
    command, or only ``names``."""
    chosen = full_app() if names is None else build_app(names)
    return _tidy(typer.main.get_command(chosen))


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
    needed = commands_needed(sys.argv[1:])
    try:  # only the command that runs is imported (its imports are its own cost)
        command(None if needed == COMMAND_MODULES else needed)(prog_name="trajbench")
    except TrajbenchError as error:
        print_error(str(error))
        sys.exit(2)
    except OSError as error:
        print_error(os_error_message(error))
        sys.exit(2)


if __name__ == "__main__":
    app()
