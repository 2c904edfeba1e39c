"""`trajbench curves`: the training loss and the selection metric against the step."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    """Add ``curves`` to the app."""

    @app.command("curves")
    def curves_command(
        runs: list[Path] = typer.Argument(
            ..., metavar="RUN", help="One or more run folders (trajbench train)."
        ),
        out: Path = typer.Option(..., "--out", help="Folder for curves.png and curves.pdf."),
    ) -> None:
        """Plot each run's training loss and selection-split minADE_K (metrics.csv) against
        the optimizer step, one line per run, into OUT/curves.png and OUT/curves.pdf."""
        from trajbench.report.curves import curves_figure

        for path in curves_figure(runs, out / "curves"):
            typer.echo(str(path))
