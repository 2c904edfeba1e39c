"""The command-line interface: the Typer app (:mod:`trajbench.cli.app`) and one module per
command under :mod:`trajbench.cli.commands`. ``_app`` (every command) is built on first
use, so that starting one command imports only that command's module."""

from typing import Any

from trajbench.cli.app import app


def __getattr__(name: str) -> Any:
    if name == "_app":
        from trajbench.cli.app import full_app

        return full_app()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["_app", "app"]
