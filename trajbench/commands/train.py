"""`trajbench train`: train Traj-LLM (or the LSTM baseline) into a run directory.

Under ``torchrun --nproc_per_node N -m trajbench train ...`` it trains with DDP.
"""

from __future__ import annotations

import os
from pathlib import Path

import typer

from trajbench.commands import options as o
from trajbench.experiment import RunConfig, train


def register(app: typer.Typer) -> None:
    """Add ``train`` to the app."""

    @app.command("train")
    def train_command(
        shards: Path = typer.Option(
            ..., "--shards", help="Converted shard folder (with manifest.json)."
        ),
        out: Path = typer.Option(
            ..., "--out", help="Run directory to create (or continue with --resume)."
        ),
        preset: o.Preset = "tiny",
        variant: str = typer.Option("full", "--variant", help="full | no_llm | no_lora | no_lane."),
        k: int = typer.Option(5, "--k", help="Number of predicted modes K (5 or 10 in the paper)."),
        fraction: float = typer.Option(
            1.0, "--fraction", help="Nested seeded fraction of the train split, in (0, 1]."
        ),
        seed: int = typer.Option(
            0, "--seed", help="Seed of the model init, data order and subset."
        ),
        epochs: o.Epochs = None,
        batch_size: o.BatchSize = None,
        lr: o.LearningRate = None,
        weight_decay: float | None = typer.Option(
            None, "--weight-decay", help="AdamW weight decay (default: the preset's)."
        ),
        lr_schedule: str = typer.Option(
            "constant", "--lr-schedule", help="constant | cosine (per epoch)."
        ),
        grad_clip: float | None = typer.Option(
            None, "--grad-clip", help="Clip the gradient norm to this value."
        ),
        backbone: o.Backbone = None,
        backbone_path: str | None = typer.Option(
            None, "--backbone-path", help="Local folder of pretrained backbone weights."
        ),
        model: str = typer.Option(
            "trajllm", "--model", help="trajllm | lstm (the learned baseline)."
        ),
        train_split: o.TrainSplit = None,
        val_split: o.ValSplit = None,
        device: o.Device = "cpu",
        max_agents: o.MaxAgents = 32,
        max_lanes: o.MaxLanes = 128,
        threads: int | None = typer.Option(
            None, "--threads", help="torch CPU threads (default: torch's)."
        ),
        resume: bool = typer.Option(
            False, "--resume", help="Continue an unfinished run from checkpoints/last.pt."
        ),
        quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
    ) -> None:
        """Train a model; writes config.json, env.json, metrics.csv/json, checkpoints/, DONE."""
        config = RunConfig(
            shards=str(shards),
            out=str(out),
            preset=preset,
            variant=variant,
            k=k,
            fraction=fraction,
            seed=seed,
            train_split=train_split,
            val_split=val_split,
            epochs=epochs,
            batch_size=batch_size,
            lr=lr,
            weight_decay=weight_decay,
            lr_schedule=lr_schedule,
            grad_clip=grad_clip,
            backbone=backbone,
            backbone_path=backbone_path,
            model=model,
            device=device,
            max_agents=max_agents,
            max_lanes=max_lanes,
            threads=threads,
        )
        run_dir = train(config, resume=resume, progress=not quiet)
        if os.environ.get("RANK", "0") == "0":  # under torchrun only rank 0 reports
            typer.echo(str(run_dir))
