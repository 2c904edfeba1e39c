"""The command-line interface: the Typer app (:mod:`trajbench.cli.app`) and one module per
command under :mod:`trajbench.cli.commands`."""

from trajbench.cli.app import _app, app

__all__ = ["_app", "app"]
