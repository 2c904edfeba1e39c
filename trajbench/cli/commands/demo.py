"""`trajbench demo`: the whole pipeline on an embedded synthetic default."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import typer
from rich.console import Console

from trajbench.cli.commands import options as o
from trajbench.cli.commands.ablate import MultiValueCommand, int_list
from trajbench.harness.options import TrainingOptions


def register(app: typer.Typer) -> None:
    """Add ``trajbench demo``."""

    @app.command("demo", cls=MultiValueCommand)
    @o.with_training_options
    def demo(
        training: TrainingOptions,
        training_given: dict[str, Any],
        out: Path = typer.Option(
            Path("results/demo"), "--out", help="Folder for data, runs and results."
        ),
        scenes: int = typer.Option(6, "--scenes", help="Synthetic scenes to generate."),
        k: list[str] | None = typer.Option(
            None, "--k", help="Numbers of modes K, e.g. --k 5 10 (default 5: under 5 minutes)."
        ),
        jobs: int | None = typer.Option(
            None, "--jobs", help="Parallel runs (default: min(4, CPU count))."
        ),
        no_progress: bool = typer.Option(False, "--no-progress", help="No progress bars."),
    ) -> None:
        """Synthesize a small nuScenes-format dataroot, convert it, run a short ablation and
        few-shot sweep (tiny preset, offline pretrained MiniLM, K = 5, 200 steps of batch 8, 16
        agents / 48 lanes: the demo's own defaults, each overridable by the training
        flags), and write the tables, curves and a few qualitative figures. A rerun reuses
        what is finished."""
        from trajbench.harness.sweep import DemoConfig, demo_training, run_demo

        console = Console()
        start = time.perf_counter()
        config = DemoConfig(
            out=out,
            scenes=scenes,
            ks=int_list(k, "--k", DemoConfig.ks),
            jobs=jobs,
            training=o.options_from_cli(demo_training(), **training_given),
            progress=not no_progress,
        )
        outcome = run_demo(config, console=console)
        for formats in [*outcome.ablation.tables.values(), *outcome.fewshot.tables.values()]:
            console.print(formats["md"].read_text(), markup=False, highlight=False, soft_wrap=True)
        console.print(
            f"demo finished in {time.perf_counter() - start:.0f} s. Results in {out}:",
            highlight=False,
        )
        console.print(f"  tables:  {out / 'tables'} (Markdown, CSV, JSON, LaTeX)", highlight=False)
        console.print(f"  curves:  {out / 'figures'} (PNG, SVG)", highlight=False)
        console.print(f"  runs:    {out / 'runs'}", highlight=False)
        console.print(f"  summary: {outcome.summary}", highlight=False)
