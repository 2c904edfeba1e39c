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
        source: str = typer.Option(
            "nuscenes",
            "--source",
            help="nuscenes (a synthetic nuScenes-format dataroot) | av2 (a synthetic AV2-layout "
            "dataset, converted on AV2's grid and studied at K = 6).",
        ),
        scenes: int | None = typer.Option(
            None,
            "--scenes",
            help="Synthetic scenes (nuscenes, default 6) or train scenarios (av2, default 48).",
        ),
        k: list[str] | None = typer.Option(
            None,
            "--k",
            help="Numbers of modes K, e.g. --k 5 10 (default 5 on nuscenes, 6 on av2).",
        ),
        jobs: int | None = typer.Option(
            None, "--jobs", help="Parallel runs (default: min(4, CPU count))."
        ),
        no_progress: o.NoProgress = False,
    ) -> None:
        """Synthesize a small nuScenes-format dataroot (or, with --source av2, an AV2-layout
        dataset), convert it, run a short ablation and few-shot sweep (tiny preset, offline
        pretrained MiniLM, K = 5 (AV2: 6), 200 (AV2: 100) steps of batch 8, 16 agents / 48
        lanes: the demo's own defaults, each overridable by the training flags), and write
        the tables, curves and a few qualitative figures. A rerun reuses what is finished."""
        from trajbench.harness.sweep import DemoConfig, demo_training, run_demo
        from trajbench.harness.sweep.demo import DEMO_KS, DEMO_SCENES, check_demo_source

        check_demo_source(source)
        console = Console()
        start = time.perf_counter()
        config = DemoConfig(
            out=out,
            source=source,
            scenes=DEMO_SCENES[source] if scenes is None else scenes,
            ks=int_list(k, "--k", DEMO_KS[source]),
            jobs=jobs,
            training=o.options_from_cli(demo_training(source), **training_given),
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
