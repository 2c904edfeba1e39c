"""`trajbench export`: an evaluated run's predictions as a benchmark submission file."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    """Add ``export`` to the app."""

    @app.command("export")
    def export_command(
        run: Path = typer.Option(
            ..., "--run", help="Evaluated run (trajbench evaluate, or evaluate --baseline --out)."
        ),
        split: str = typer.Option(..., "--split", help="The evaluated split to export."),
        fmt: str = typer.Option(
            ..., "--format", help="nuscenes (challenge JSON) | av2 (ChallengeSubmission Parquet)."
        ),
        out: Path = typer.Option(..., "--out", help="Submission file to write."),
        shards: Path | None = typer.Option(
            None, "--shards", help="Shard folder (default: the one RUN was evaluated on)."
        ),
    ) -> None:
        """Write RUN/predictions_<split>.parquet in the global frame as a submission:
        nuscenes = [{instance, sample, prediction [K][12][2], probabilities [K]}];
        av2 = one row per scenario, track and mode, 60 x and 60 y, probabilities summing
        to 1 per scenario."""
        from trajbench.eval.submission import export_run

        summary = export_run(run, split, fmt, out, shards)
        typer.echo(json.dumps(summary, sort_keys=True))
