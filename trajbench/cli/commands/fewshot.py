"""`trajbench fewshot`: the paper's few-shot study (Tables VII and VIII, and curves)."""

from __future__ import annotations

import typer
from rich.console import Console

from trajbench.cli.commands import options as o
from trajbench.cli.commands.ablate import MultiValueCommand, settings_from_options
from trajbench.harness.options import FEWSHOT_BUDGETS, TrainingOptions


def register(app: typer.Typer) -> None:
    """Add ``trajbench fewshot``."""

    @app.command("fewshot", cls=MultiValueCommand)
    @o.with_training_options
    def fewshot(
        training: TrainingOptions,
        shards: o.Shards,
        out: o.Out,
        ratios: str = typer.Option(
            "0.1..0.5",
            "--ratios",
            help="Training fractions: a range START..END (with --step) or a list 0.1,0.25,0.5.",
        ),
        step: float | None = typer.Option(
            None, "--step", help="Step of a --ratios range (default 0.1)."
        ),
        budget: str = typer.Option(
            "equal",
            "--fewshot-budget",
            help=f"{' | '.join(FEWSHOT_BUDGETS)}: every ratio trains the full-data --steps, "
            "or --steps times the ratio.",
        ),
        k: o.Ks = None,
        seeds: o.Seeds = None,
        jobs: o.Jobs = 1,
        variant: str = typer.Option("full", "--variant", help="Which Traj-LLM variant to train."),
        no_full: bool = typer.Option(False, "--no-full", help="Skip the 100 % reference run."),
        bootstrap: o.Bootstrap = 1000,
        bootstrap_seed: o.BootstrapSeed = 0,
        folds: o.Folds = None,
        fold_seed: o.FoldSeed = 0,
        report_checkpoint: o.ReportCheckpoint = "selected",
        columns: o.Columns = "full",
        no_progress: o.NoProgress = False,
    ) -> None:
        """Train on nested seeded subsets of the training split (each ratio, the same step
        budget unless --fewshot-budget proportional), evaluate on the same report split,
        and write Tables VII/VIII and the curves of minADE, minFDE and MR against the
        ratio (PNG and SVG) for each K."""
        from trajbench.core.io import output_lock
        from trajbench.harness.sweep import FewshotConfig, parse_ratios, print_outcome, run_fewshot
        from trajbench.harness.sweep.folds import FoldSettings

        parsed = parse_ratios(ratios, step)
        settings = settings_from_options(
            training,
            shards=shards,
            out=out,
            k=k,
            seeds=seeds,
            jobs=jobs,
            no_progress=no_progress,
            report_checkpoint=report_checkpoint,
            columns=columns,
        )
        config = FewshotConfig(
            settings=settings,
            ratios=parsed,
            variant=variant,
            include_full=not no_full,
            budget=budget,
            bootstrap=bootstrap,
            bootstrap_seed=bootstrap_seed,
            folds=FoldSettings(folds, fold_seed),
        )
        console = Console()
        with output_lock(settings.out, "fewshot"):  # one sweep per output folder
            outcome = run_fewshot(config, console=console)
        print_outcome(outcome, console, settings.out)
