"""`trajbench evaluate`: predict a split with a trained run; write predictions and metrics."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    """Add ``evaluate`` to the app."""

    @app.command("evaluate")
    def evaluate_command(
        run: Path = typer.Option(..., "--run", help="Run directory written by `trajbench train`."),
        split: str = typer.Option("val", "--split", help="Split to predict (e.g. val, mini_val)."),
        shards: Path | None = typer.Option(
            None, "--shards", help="Shard folder (default: the run's)."
        ),
        checkpoint: str = typer.Option(
            "best", "--checkpoint", help="best | last | a checkpoint path."
        ),
        device: str = typer.Option("cpu", "--device", help="cpu | cuda."),
        threads: int | None = typer.Option(
            None, "--threads", help="torch CPU threads (default: the run's)."
        ),
    ) -> None:
        """Write RUN/predictions_<split>.parquet, RUN/per_sample_<split>.parquet and
        RUN/metrics_<split>.json; print the metrics (k = 1 and K), the off-road rate and
        the ground truth's own off-road rate per location (the off-road floor).

        Shards that do not match the run's (frame, lane segment points, history / future
        steps, schema version) are refused."""
        from trajbench.harness.experiment import (
            evaluate,  # imports torch: only when the command runs
        )

        result = evaluate(
            run, split=split, shards=shards, checkpoint=checkpoint, device=device, threads=threads
        )
        keys = (
            "split",
            "num_samples",
            "metrics",
            "offroad_rate",
            "offroad_rate_per_location",
            "offroad_floor",
            "offroad_floor_per_location",
            "offroad_note",
        )
        summary = {key: result[key] for key in keys if key in result}
        typer.echo(json.dumps(summary, indent=2, sort_keys=True))
