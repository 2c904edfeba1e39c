"""`trajbench plot`: qualitative figures of a run's predictions, as the paper's Figs. 9-10."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console


def register(app: typer.Typer) -> None:
    """Add ``trajbench plot``."""

    @app.command("plot")
    def plot(
        run: Path = typer.Option(..., "--run", help="A finished run directory (trajbench train)."),
        samples: int = typer.Option(8, "--samples", help="How many samples to draw."),
        out: Path = typer.Option(..., "--out", help="Folder for the PNGs (one per sample)."),
        split: str | None = typer.Option(
            None, "--split", help="Split to plot (default: the run's val split)."
        ),
        seed: int = typer.Option(0, "--seed", help="Seed of the choice of samples."),
        frame: str = typer.Option(
            "agent", "--frame", help="agent (target at the origin, heading +y) | global."
        ),
        shards: Path | None = typer.Option(
            None, "--shards", help="Shard folder (default: the run's)."
        ),
        svg: bool = typer.Option(False, "--svg", help="Also write SVG."),
        checkpoint: str = typer.Option(
            "best", "--checkpoint", help="Whose predictions: best | last | a checkpoint path."
        ),
        sample: list[str] | None = typer.Option(
            None, "--sample", help="Draw this sample id (repeatable); overrides --samples."
        ),
    ) -> None:
        """Qualitative figures of a run's predictions, one PNG per sample (paper Figs. 9-10).

        Lane segments (grey), other agents (dark grey), the target's history (blue), the
        ground truth (green) and the K predictions (red) with their probabilities.
        Evaluates the run on the split first if it has no predictions."""
        from trajbench import report
        from trajbench.core.errors import ConfigError
        from trajbench.core.io import check_seed

        # checked before anything is evaluated or written
        if samples < 1:
            raise ConfigError(f"--samples must be >= 1, got {samples}")
        check_seed(seed)
        if frame not in ("agent", "global"):
            raise ConfigError(f"--frame must be agent or global, got {frame!r}")
        record = report.run_record(run)
        chosen_split = split or _default_split(record)
        console = Console()
        if report.predictions_path(run, chosen_split, checkpoint) is None:
            from trajbench.harness.experiment import evaluate

            console.print(
                f"{run}: no predictions of checkpoint {checkpoint} on {chosen_split}; "
                "evaluating first",
                markup=False,
                highlight=False,
            )
            evaluate(
                run, split=chosen_split, shards=shards, checkpoint=checkpoint, per_checkpoint=True
            )
        scenes = report.qualitative_scenes(
            run,
            chosen_split,
            samples,
            seed=seed,
            frame=frame,
            shards=shards,
            checkpoint=checkpoint,
            sample_ids=sample or None,
        )
        formats = ("png", "svg") if svg else ("png",)
        written = []
        for scene in scenes:
            written += report.sample_figure(
                scene, out / report.safe_file_name(scene.sample_id), formats
            )
        console.print(f"{len(scenes)} figures of {run} ({chosen_split}) in {out}:", soft_wrap=True)
        for path in written:
            console.print(f"  {path}", markup=False, highlight=False, soft_wrap=True)


def _default_split(record: dict[str, object]) -> str:
    """The split a run reports on: ``report_split`` from config.json's ``data`` or
    ``run`` (``run.training``) entries."""
    from trajbench.core.errors import DataError

    places: list[object] = [record.get("data"), record.get("run")]
    run = record.get("run")
    if isinstance(run, dict):
        places.append(run.get("training"))
    for place in places:
        if isinstance(place, dict) and place.get("report_split"):
            return str(place["report_split"])
    raise DataError("the run's config.json names no report split; pass --split")
