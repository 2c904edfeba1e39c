"""`trajbench regress`: the metric regression check against a committed baseline."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import typer
from rich.console import Console

from trajbench.cli.commands import options as o
from trajbench.harness.options import TrainingOptions


def register(app: typer.Typer) -> None:
    """Add ``trajbench regress``."""

    @app.command("regress")
    @o.with_training_options
    def regress(
        training: TrainingOptions,
        training_given: dict[str, Any],
        baseline: Path | None = typer.Option(
            None,
            "--baseline",
            help="The baseline JSON (default: the committed leaderboards/regression.json, "
            "shipped with the package).",
        ),
        update: bool = typer.Option(
            False, "--update", help="Write the measured metrics as the new baseline."
        ),
        reset_config: bool = typer.Option(
            False,
            "--reset-config",
            help="With --update: take the code's default configuration, "
            "not the one stored in the baseline.",
        ),
        workdir: Path | None = typer.Option(
            None, "--workdir", help="Keep the data and the run here."
        ),
        quiet: o.NoProgress = False,
    ) -> None:
        """Train and evaluate a fixed tiny configuration on fixed seeded synthetic data and
        compare every metric with the baseline (lower is better; Traj-LLM's: the mean over
        the baseline's seeds; tolerance abs + rel * |b|, for Traj-LLM at least z * sd *
        sqrt(2 / n) from the seed spread measured at --update, all stored in the
        baseline). Exit 1 and a table of what got worse on a regression."""
        from trajbench.harness import regress as r
        from trajbench.harness.sweep.model_options import describe_in_effect

        console = Console()
        baseline = baseline or r.DEFAULT_BASELINE
        previous = r.load_baseline(baseline) if baseline.is_file() else None
        if previous is None and not update:
            r.load_baseline(baseline)  # raises with the hint to create it
        config = (
            r.RegressConfig()
            if reset_config or previous is None
            else r.RegressConfig.from_dict(previous.get("config", {}))
        )
        if training_given:  # flags given on the command line override the stored options
            config = replace(config, training=o.options_from_cli(config.training, **training_given))
        console.print(
            f"regress: {config.preset} Traj-LLM ({config.variant}, K={config.k}, "
            f"{config.training.steps} steps, {config.fraction:g} of {config.train_split}) and baselines "
            f"{', '.join(config.baselines)} on {config.scenes} synthetic scenes (seed "
            f"{config.synth_seed}), evaluated on {config.val_split}"
            + (
                f"; Traj-LLM model options {in_effect}"
                if (in_effect := describe_in_effect(config.training.model_options, config.preset))
                != "none"
                else ""
            ),
            highlight=False,
            soft_wrap=True,
        )
        if not update:
            assert previous is not None
            r.check_model_identity(config, previous, baseline)  # before any training
        seeds = config.spread_seeds if update else config.seeds
        console.print(
            f"Traj-LLM seeds {', '.join(map(str, seeds))}"
            + (
                f" (the spread of all {len(seeds)} sets the tolerance; "
                f"the baseline is the mean over {', '.join(map(str, config.seeds))})"
                if update
                else " (their mean is checked)"
            ),
            highlight=False,
            soft_wrap=True,
        )

        def on_seed(seed: int, values: Any, seconds: float) -> None:
            shown = ", ".join(f"{n.split('/')[-1]} {v:.4f}" for n, v in sorted(values.items()))
            console.print(f"  seed {seed}: {shown} ({seconds:.1f} s)", highlight=False)

        measurement = r.measure(config, workdir, progress=not quiet, seeds=seeds, on_seed=on_seed)
        console.print(
            f"measured {len(measurement.metrics)} metrics in {measurement.seconds:.1f} s",
            highlight=False,
        )
        if update:
            payload = r.baseline_payload(config, measurement, previous)
            if previous is not None:
                console.print(
                    r.render(r.compare(measurement.metrics, previous)),
                    markup=False,
                    highlight=False,
                    soft_wrap=True,
                )
            r.write_baseline(baseline, payload)
            console.print(f"wrote the baseline {baseline}; commit it", highlight=False)
            return
        assert previous is not None
        comparisons = r.compare(measurement.metrics, previous)
        if (
            previous.get("data_fingerprint")
            and previous["data_fingerprint"] != measurement.data_fingerprint
        ):
            console.print(
                "note: the synthetic data differs from the baseline's (data fingerprint "
                f"{measurement.data_fingerprint[:12]} vs {str(previous['data_fingerprint'])[:12]}): "
                "the generator or the converter changed",
                highlight=False,
                soft_wrap=True,
            )
        hint = r.UPDATE_COMMAND.format(path=baseline)
        if r.failed(comparisons):
            bad = [c for c in comparisons if c.status in ("worse", "missing")]
            console.print(
                f"[bold red]REGRESSION[/]: {len(bad)} of {len(comparisons)} metrics got worse "
                "(or are missing) beyond the tolerance:",
                highlight=False,
            )
            console.print(
                r.render(comparisons, only=("worse", "missing")),
                markup=False,
                highlight=False,
                soft_wrap=True,
            )
            console.print(
                f"If the change is intended, update the baseline with `{hint}` and commit it.",
                highlight=False,
                soft_wrap=True,
            )
            raise typer.Exit(1)
        console.print(r.render(comparisons), markup=False, highlight=False, soft_wrap=True)
        better = [c for c in comparisons if c.status == "better"]
        new = [c for c in comparisons if c.status == "new"]
        if better or new:
            console.print(
                f"{len(better)} metrics improved beyond the tolerance and {len(new)} are new: "
                f"record them with `{hint}` and commit the file.",
                highlight=False,
                soft_wrap=True,
            )
        console.print(
            f"[bold green]ok[/]: no metric regressed ({len(comparisons)} compared)", highlight=False
        )
