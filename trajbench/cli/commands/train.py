"""`trajbench train`: train Traj-LLM (or the LSTM baseline) into a run directory.

Under ``torchrun --nproc_per_node N -m trajbench train ...`` it trains with DDP.
The trainer (and torch) is imported when the command runs, not when the CLI loads.
"""

from __future__ import annotations

import os
from pathlib import Path

import typer

from trajbench.cli.commands import options as o
from trajbench.core.errors import ConfigError
from trajbench.harness.options import TrainingOptions
from trajllm.config import VARIANTS


def register(app: typer.Typer) -> None:
    """Add ``train`` to the app."""

    @app.command("train")
    @o.with_training_options
    def train_command(
        training: TrainingOptions,
        shards: Path = typer.Option(
            ..., "--shards", help="Converted shard folder (with manifest.json)."
        ),
        out: Path = typer.Option(
            ..., "--out", help="Run directory to create (or continue with --resume)."
        ),
        variant: str = typer.Option("full", "--variant", help=" | ".join(VARIANTS) + "."),
        k: int = typer.Option(5, "--k", help="Number of predicted modes K (5 or 10 in the paper)."),
        fraction: float = typer.Option(
            1.0, "--fraction", help="Nested seeded fraction of the train split, in (0, 1]."
        ),
        seed: int = typer.Option(
            0, "--seed", help="Seed of the model init, data order and subset."
        ),
        model: str = typer.Option(
            "trajllm",
            "--model",
            help="trajllm | lstm (the learned baseline) | lstm_cv (the LSTM, CV-anchored) | "
            "your own: package.module:factory or a trajbench.models entry point "
            "(docs/extending.md).",
        ),
        resume: bool = typer.Option(
            False, "--resume", help="Continue an unfinished run from checkpoints/last.pt."
        ),
        quiet: o.NoProgress = False,
    ) -> None:
        """Train a model for a step budget; writes config.json, env.json, metrics.csv/json
        (one row per evaluation), checkpoints/ (best on the selection split, last), DONE."""
        from trajbench.harness.experiment import RunConfig, train

        if model != "trajllm" and training.model_options:
            raise ConfigError(
                f"--model-option applies to Traj-LLM only; --model {model} has its own config "
                "(drop the --model-option flags)"
            )
        config = RunConfig(
            shards=str(shards),
            out=str(out),
            model=model,
            variant=variant,
            k=k,
            fraction=fraction,
            seed=seed,
            training=training,
        )
        run_dir = train(config, resume=resume, progress=not quiet)
        if os.environ.get("RANK", "0") == "0":  # under torchrun only rank 0 reports
            typer.echo(str(run_dir))
