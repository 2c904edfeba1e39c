"""`trajbench inspect SHARDS [--split S] [--plot N --out DIR]`: summary table and sample plots."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from trajbench.core.errors import ConfigError


def register(app: typer.Typer) -> None:
    """Add ``inspect`` to the app."""

    @app.command("inspect")
    def inspect_command(
        shards: Path = typer.Argument(..., help="Converted shard folder (with manifest.json)."),
        split: list[str] = typer.Option(
            None,
            "--split",
            help="Split(s) to summarise (default: all); the first one is plotted. Repeatable.",
        ),
        plot: int = typer.Option(0, "--plot", help="Draw this many samples as PNG (needs --out)."),
        out: Path | None = typer.Option(None, "--out", help="Folder for the PNGs."),
        seed: int | None = typer.Option(
            None,
            "--seed",
            help="Draw the plotted samples with this seed (default: the first N in file order).",
        ),
        sample: list[str] = typer.Option(
            None, "--sample", help="Plot this sample id (repeatable; instead of --plot N)."
        ),
        verify: bool = typer.Option(
            False,
            "--verify",
            help="Also check every shard's sha256 against manifest.json (reads every byte).",
        ),
    ) -> None:
        """Print samples per split, agents and lanes per sample, history lengths, speeds; draw samples.

        Every shard is checked on open (Parquet footer, schema version and columns, size
        and row count against the manifest, finite coordinates); ``--verify`` adds the
        full sha256 of every shard.
        """
        from trajbench.harness.shard_summary import plot_samples, summarize, summary_table
        from trajbench.harness.shard_summary import verify as verify_checksums

        splits = list(split or [])
        wanted = list(sample or [])
        if (plot or wanted) and out is None:
            raise ConfigError("--plot / --sample need --out DIR for the PNG files")
        console = Console()
        if verify:
            checked = verify_checksums(shards, splits or None)
            console.print(
                f"verified {sum(checked.values())} shard(s) of {shards} against the manifest's sha256: "
                + ", ".join(f"{name} {n}" for name, n in checked.items()),
                markup=False,
                highlight=False,
            )
        console.print(summary_table(summarize(shards, splits or None)))
        if (plot or wanted) and out is not None:
            paths = plot_samples(
                shards, splits[0] if splits else None, plot, out, seed=seed, sample_ids=wanted
            )
            console.print(f"wrote {len(paths)} plot(s) to {out}", markup=False, highlight=False)
            for path in paths:
                console.print(f"  {path}", markup=False, highlight=False)
