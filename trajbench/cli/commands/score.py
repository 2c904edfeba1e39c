"""`trajbench score`: a submission file (nuScenes JSON or AV2 Parquet) scored locally."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    """Add ``score`` to the app."""

    @app.command("score")
    def score_command(
        file: Path = typer.Argument(..., help="Submission: .json (nuScenes) or .parquet (AV2)."),
        shards: Path = typer.Option(..., "--shards", help="Shard folder with the ground truth."),
        split: str = typer.Option(..., "--split", help="Split the submission predicts."),
        fmt: str | None = typer.Option(
            None, "--format", help="nuscenes | av2 (default: from the file's suffix)."
        ),
        out: Path | None = typer.Option(
            None, "--out", help="Also write the scores (with per-target values) to this JSON."
        ),
    ) -> None:
        """Print the submission's metrics at the benchmark's conventions (nuScenes: the
        devkit's minADE / minFDE / MissRateTopK_2 at k = 1, 5, 10; AV2: minADE_6,
        minFDE_6, MR_6, brier-minFDE_6 and the multi-world metrics), each with its
        convention. A submission with missing, extra or duplicated entries, wrong shapes,
        non-finite values, AV2 probabilities not summing to 1 or over 25 nuScenes modes
        is refused with one line naming the first offending record (exit 2)."""
        from trajbench import schema
        from trajbench.eval.submission import score_file

        scores = score_file(file, shards, split, fmt)
        per_target = scores.pop("per_target")
        if out is not None:
            schema.atomic_write_json(
                out,
                {**scores, "per_target": {n: v.tolist() for n, v in per_target.items()}},
                allow_nan=False,
            )
        typer.echo(json.dumps(scores, indent=2, sort_keys=True))
