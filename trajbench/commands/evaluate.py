"""`trajbench evaluate` (not yet implemented: registers nothing)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add the command to the app. Placeholder until the command is built."""
