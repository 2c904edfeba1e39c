"""`trajbench ablate`: the paper's ablation study (Tables V and VI), plus baselines.

Also home of :class:`MultiValueCommand`, which lets ``--k 5 10 --seeds 0 1 2`` take
several values after one flag (click options take one value each; the command
rewrites ``--k 5 10`` to ``--k 5 --k 10`` before parsing). Comma lists (``--k 5,10``)
and repeated flags work as well.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import typer
from rich.console import Console
from typer.core import TyperCommand

from trajbench.cli.commands import options as o
from trajbench.core.errors import ConfigError
from trajbench.harness.options import TrainingOptions
from trajllm.config import VARIANTS

MULTI_VALUE_OPTIONS = ("--k", "--seeds", "--variants", "--baselines")


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def expand_multi_values(args: Sequence[str], names: Sequence[str]) -> list[str]:
    """``[--k, 5, 10, --out, X]`` -> ``[--k, 5, --k, 10, --out, X]`` for the given flags."""
    out: list[str] = []
    current: str | None = None
    values_seen = 0
    for token in args:
        if token == "--":
            current = None
            out.append(token)
            continue
        if token.startswith("-") and not _is_number(token):
            current = token if token in names else None
            values_seen = 0
            out.append(token)
            continue
        if current is not None:
            if values_seen:
                out.append(current)
            values_seen += 1
        out.append(token)
    return out


class MultiValueCommand(TyperCommand):
    """A typer command whose multi-value flags accept several space-separated values."""

    multi_value_options: ClassVar[tuple[str, ...]] = MULTI_VALUE_OPTIONS

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        return super().parse_args(ctx, expand_multi_values(args, self.multi_value_options))


def int_list(values: Sequence[str] | None, flag: str, default: Sequence[int]) -> tuple[int, ...]:
    """Integers from repeated / comma-separated flag values; ConfigError when malformed."""
    if not values:
        return tuple(default)
    out: list[int] = []
    for value in values:
        for token in str(value).split(","):
            token = token.strip()
            if not token:
                raise ConfigError(f"{flag}: empty value in {list(values)}")
            try:
                out.append(int(token))
            except ValueError:
                raise ConfigError(f"{flag}: {token!r} is not an integer") from None
    return tuple(out)


def str_list(values: Sequence[str] | None) -> tuple[str, ...] | None:
    if not values:
        return None
    return tuple(t.strip() for v in values for t in str(v).split(",") if t.strip())


def settings_from_options(training: TrainingOptions, **options: Any) -> Any:
    """A :class:`trajbench.harness.sweep.SweepSettings` from the shared CLI options."""
    from trajbench.harness.sweep import SweepSettings

    return SweepSettings(
        shards=Path(options["shards"]),
        out=Path(options["out"]),
        training=training,
        ks=int_list(options["k"], "--k", (5, 10)),
        seeds=int_list(options["seeds"], "--seeds", options.get("default_seeds", (0,))),
        jobs=options["jobs"],
        progress=not options["no_progress"],
        report_checkpoint=options.get("report_checkpoint", "selected"),
        columns=options.get("columns", "full"),
    )


def register(app: typer.Typer) -> None:
    """Add ``trajbench ablate``."""

    @app.command("ablate", cls=MultiValueCommand)
    @o.with_training_options
    def ablate(
        training: TrainingOptions,
        shards: o.Shards,
        out: o.Out,
        k: o.Ks = None,
        seeds: o.Seeds = None,
        jobs: o.Jobs = 1,
        variants: list[str] = typer.Option(
            None, "--variants", help=f"Subset of {' '.join(VARIANTS)} (default all)."
        ),
        baselines: list[str] = typer.Option(
            None, "--baselines", help="Baselines to evaluate (default: every registered one)."
        ),
        no_baselines: bool = typer.Option(
            False, "--no-baselines", help="Evaluate no non-learned baseline."
        ),
        no_lstm: bool = typer.Option(
            False, "--no-lstm", help="Do not train the learned LSTM baseline."
        ),
        lstm_cv: bool = typer.Option(
            False,
            "--lstm-cv",
            help="Also train the LSTM with the constant-velocity trajectory anchor (model "
            "lstm_cv): the control for Traj-LLM's trajectory_anchor=constant_velocity "
            "(on in the tiny preset, or set by --model-option).",
        ),
        model: list[str] | None = typer.Option(
            None,
            "--model",
            help="Also train your own model, package.module:factory or an entry point of "
            "trajbench.models (docs/extending.md), as a learned row; repeatable.",
        ),
        bootstrap: o.Bootstrap = 1000,
        bootstrap_seed: o.BootstrapSeed = 0,
        folds: o.Folds = None,
        fold_seed: o.FoldSeed = 0,
        report_checkpoint: o.ReportCheckpoint = "selected",
        columns: o.Columns = "full",
        no_progress: o.NoProgress = False,
    ) -> None:
        """Train and evaluate Traj-LLM and its ablations (w/o LLM, w/o LoRA, w/o Lane) on the
        same data and seeds (default 3), select each run's checkpoint on the selection
        split, evaluate them and the baselines on the report split, and write the paper's
        Tables V/VI (one per K) as Markdown, CSV, JSON and LaTeX under OUT/tables."""
        from trajbench.core.io import output_lock
        from trajbench.harness.sweep import VARIANTS, AblationConfig, print_outcome, run_ablation
        from trajbench.harness.sweep.folds import FoldSettings

        settings = settings_from_options(
            training,
            shards=shards,
            out=out,
            k=k,
            seeds=seeds,
            jobs=jobs,
            no_progress=no_progress,
            default_seeds=(0, 1, 2),
            report_checkpoint=report_checkpoint,
            columns=columns,
        )
        chosen = str_list(variants) or VARIANTS
        config = AblationConfig(
            settings=settings,
            variants=tuple(v for v in VARIANTS if v in chosen)
            if set(chosen) <= set(VARIANTS)
            else chosen,
            baselines=() if no_baselines else str_list(baselines),
            learned_baselines=(() if no_lstm else ("lstm",))
            + (("lstm_cv",) if lstm_cv else ())
            + tuple(model or ()),
            bootstrap=bootstrap,
            bootstrap_seed=bootstrap_seed,
            folds=FoldSettings(folds, fold_seed),
        )
        console = Console()
        with output_lock(settings.out, "ablate"):  # one sweep per output folder
            outcome = run_ablation(config, console=console)
        print_outcome(outcome, console, settings.out)
