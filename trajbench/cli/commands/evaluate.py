"""`trajbench evaluate`: predict a split with a trained run; write predictions and metrics."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer
from rich.console import Console

from trajbench.cli.commands import options as o


def register(app: typer.Typer) -> None:
    """Add ``evaluate`` to the app."""

    @app.command("evaluate")
    def evaluate_command(
        run: Path | None = typer.Option(
            None, "--run", help="Run directory written by `trajbench train`."
        ),
        split: str = typer.Option("val", "--split", help="Split to predict (e.g. val, mini_val)."),
        shards: Path | None = typer.Option(
            None, "--shards", help="Shard folder (default: the run's)."
        ),
        checkpoint: str = typer.Option(
            "best",
            "--checkpoint",
            help="best (selected on the selection split; the final model without one) | "
            "last | a checkpoint path.",
        ),
        device: o.EvalDevice = "auto",
        threads: int | None = typer.Option(
            None, "--threads", help="torch CPU threads (default: the run's)."
        ),
        baseline: str | None = typer.Option(
            None, "--baseline", help="Evaluate this registered baseline instead of a run."
        ),
        out: Path | None = typer.Option(
            None,
            "--out",
            help="Folder for the predictions and metrics (default: RUN; with --baseline: "
            "required).",
        ),
        k: int = typer.Option(5, "--k", help="With --baseline: modes (AV2: 6)."),
    ) -> None:
        """Write predictions_<split>_<checkpoint>.parquet,
        per_sample_<split>_<checkpoint>.parquet and metrics_<split>_<checkpoint>.json in RUN
        (or --out) (checkpoint: best, last, or the checkpoint file's stem), so the evaluations of two
        checkpoints never replace each other; print the checkpoint and its step, the
        metrics (k = 1 and K), the off-road rate and the ground truth's own off-road rate
        per location (the off-road floor).

        Shards that do not match the run's (frame, lane segment points, history / future
        steps, schema version) are refused. With --baseline NAME --shards DIR --out OUT:
        predictions_/per_sample_/metrics_<split> files for a registered baseline, in OUT."""
        if baseline is not None or run is None:
            chosen = "cpu" if device == "auto" else device
            result = _evaluate_baseline(baseline, run, shards, split, out, k, chosen)
            typer.echo(json.dumps(_summary(result), indent=2, sort_keys=True))
            return
        from trajbench.harness.experiment import (
            evaluate,  # imports torch: only when the command runs
        )
        from trajbench.report.scenes import checkpoint_suffix

        result = evaluate(
            run,
            split=split,
            shards=shards,
            checkpoint=checkpoint,
            device=device,
            threads=threads,
            out_dir=out,
            per_checkpoint=True,
        )
        provenance = result.get("provenance", {})
        step = provenance.get("checkpoint_step", provenance.get("checkpoint_epoch"))
        unit = "step" if "checkpoint_step" in provenance else "epoch"
        suffix = checkpoint_suffix(checkpoint)
        where = run if out is None else out
        Console(stderr=True).print(
            f"{where}: checkpoint {checkpoint} ({unit} {step}) on {split}, "
            f"{result.get('num_samples')} samples -> metrics_{split}{suffix}.json, "
            f"predictions_{split}{suffix}.parquet, per_sample_{split}{suffix}.parquet",
            highlight=False,
            markup=False,
            soft_wrap=True,
        )
        summary = _summary(result)
        summary["checkpoint"] = checkpoint
        summary[f"checkpoint_{unit}"] = step
        typer.echo(json.dumps(summary, indent=2, sort_keys=True))


def _summary(result: dict[str, Any]) -> dict[str, Any]:
    """The printed part of an evaluation's metrics JSON."""
    keys = (
        "split",
        "num_samples",
        "metrics",
        "offroad_rate",
        "offroad_rate_per_location",
        "offroad_floor",
        "offroad_floor_per_location",
        "offroad_note",
        "metrics_note",
    )
    return {key: result[key] for key in keys if key in result}


def _evaluate_baseline(
    baseline: str | None,
    run: Path | None,
    shards: Path | None,
    split: str,
    out: Path | None,
    k: int,
    device: str,
) -> dict:
    """``evaluate --baseline NAME --shards DIR --split S --out DIR``: the baseline's
    predictions_/per_sample_/metrics_<split> files in OUT, as a run's evaluation writes."""
    from trajbench.core.errors import ConfigError
    from trajbench.eval.baseline_run import evaluate_baseline

    if baseline is None or run is not None:
        raise ConfigError("pass either --run RUN or --baseline NAME (with --shards and --out)")
    if shards is None or out is None:
        raise ConfigError("--baseline needs --shards DIR and --out DIR")
    return evaluate_baseline(baseline, shards, split, out, k, device=device)
