"""Options shared by the training commands (`train`, `ablate`, `fewshot`), declared once.

Each alias is an ``Annotated`` type carrying its ``typer.Option``; a command writes
``preset: Preset = "tiny"`` and gets the same flag, help text and parsing everywhere.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

Shards = Annotated[
    Path, typer.Option("--shards", help="Converted shard folder (trajbench convert / synth).")
]
Out = Annotated[
    Path,
    typer.Option(
        "--out", help="Results folder (runs, tables, figures); reruns reuse finished runs."
    ),
]
Preset = Annotated[str, typer.Option("--preset", help="Model preset: tiny | small | paper.")]
Ks = Annotated[
    list[str] | None, typer.Option("--k", help="Numbers of modes K, e.g. --k 5 10 (default 5 10).")
]
Seeds = Annotated[
    list[str] | None, typer.Option("--seeds", help="Seeds, e.g. --seeds 0 1 2 (default 0).")
]
Jobs = Annotated[int, typer.Option("--jobs", help="Runs trained in parallel (processes).")]
Epochs = Annotated[int | None, typer.Option("--epochs", help="Epochs (default: the preset's).")]
BatchSize = Annotated[
    int | None, typer.Option("--batch-size", help="Global batch size (default: preset).")
]
LearningRate = Annotated[
    float | None, typer.Option("--lr", help="Learning rate (default: preset).")
]
Backbone = Annotated[
    str | None, typer.Option("--backbone", help="gpt2 | minilm | random-gpt2 (default: preset).")
]
BackbonePath = Annotated[
    Path | None, typer.Option("--backbone-path", help="Local pretrained GPT-2 directory.")
]
Device = Annotated[str, typer.Option("--device", help="cpu | cuda | cuda:N.")]
TrainSplit = Annotated[
    str | None, typer.Option("--train-split", help="Default: train, else mini_train.")
]
ValSplit = Annotated[str | None, typer.Option("--val-split", help="Default: val, else mini_val.")]
MaxAgents = Annotated[
    int, typer.Option("--max-agents", help="Agents per sample, nearest first (incl. the target).")
]
MaxLanes = Annotated[
    int, typer.Option("--max-lanes", help="Lane segments per sample, nearest first.")
]
NoProgress = Annotated[bool, typer.Option("--no-progress", help="No progress bars.")]
