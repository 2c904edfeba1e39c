"""`trajbench fewshot`: the paper's few-shot study (Tables VII and VIII, and curves)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from trajbench.commands.ablate import MultiValueCommand, settings_from_options


def register(app: typer.Typer) -> None:
    """Add ``trajbench fewshot``."""

    @app.command("fewshot", cls=MultiValueCommand)
    def fewshot(
        shards: Path = typer.Option(..., "--shards", help="Converted shard folder."),
        out: Path = typer.Option(..., "--out", help="Results folder (runs, tables, figures)."),
        ratios: str = typer.Option(
            "0.1..0.5",
            "--ratios",
            help="Training fractions: a range START..END (with --step) or a list 0.1,0.25,0.5.",
        ),
        step: float | None = typer.Option(
            None, "--step", help="Step of a --ratios range (default 0.1)."
        ),
        preset: str = typer.Option("tiny", "--preset", help="Model preset: tiny | small | paper."),
        k: list[str] = typer.Option(
            None, "--k", help="Numbers of modes K, e.g. --k 5 10 (default 5 10)."
        ),
        seeds: list[str] = typer.Option(
            None, "--seeds", help="Seeds, e.g. --seeds 0 1 2 (default 0)."
        ),
        jobs: int = typer.Option(1, "--jobs", help="Runs trained in parallel (processes)."),
        epochs: int | None = typer.Option(None, "--epochs", help="Epochs (default: the preset's)."),
        batch_size: int | None = typer.Option(
            None, "--batch-size", help="Global batch size (default: preset)."
        ),
        lr: float | None = typer.Option(None, "--lr", help="Learning rate (default: preset)."),
        backbone: str | None = typer.Option(
            None, "--backbone", help="gpt2 | minilm | random-gpt2 (default: preset)."
        ),
        backbone_path: Path | None = typer.Option(
            None, "--backbone-path", help="Local pretrained GPT-2 directory."
        ),
        device: str = typer.Option("cpu", "--device", help="cpu | cuda | cuda:N."),
        train_split: str | None = typer.Option(
            None, "--train-split", help="Default: train, else mini_train."
        ),
        val_split: str | None = typer.Option(
            None, "--val-split", help="Default: val, else mini_val."
        ),
        max_agents: int = typer.Option(
            32, "--max-agents", help="Agents per sample, nearest first (incl. the target)."
        ),
        max_lanes: int = typer.Option(
            128, "--max-lanes", help="Lane segments per sample, nearest first."
        ),
        variant: str = typer.Option("full", "--variant", help="Which Traj-LLM variant to train."),
        no_full: bool = typer.Option(False, "--no-full", help="Skip the 100 % reference run."),
        no_progress: bool = typer.Option(False, "--no-progress", help="No progress bars."),
    ) -> None:
        """Train on nested seeded subsets of the training split (each ratio), always
        evaluate on the same full val split, and write Tables VII/VIII and the curves of
        minADE, minFDE and MR against the ratio (PNG and SVG) for each K."""
        from trajbench.sweep import FewshotConfig, parse_ratios, print_outcome, run_fewshot

        parsed = parse_ratios(ratios, step)
        settings = settings_from_options(**locals())
        config = FewshotConfig(
            settings=settings, ratios=parsed, variant=variant, include_full=not no_full
        )
        console = Console()
        outcome = run_fewshot(config, console=console)
        print_outcome(outcome, console, settings.out)
