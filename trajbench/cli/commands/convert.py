"""`trajbench convert`: a nuScenes dataroot (or ScenarioNet folder) -> trajbench shards.

    trajbench convert DATAROOT --version v1.0-trainval --split train --out DIR

writes ``DIR/<split>/shard-*.parquet``, ``DIR/maps/<location>.drivable.wkb`` and
``DIR/manifest.json``. Reruns skip finished shards; bad input fails before any shard is
written, with a message naming the file and the record (exit code 2).

    trajbench convert --source scenarionet DIR --split-mode single --split test --out DIR

puts every scenario of a ScenarioNet folder (one is enough) in the one split ``test``,
for ``trajbench evaluate --run RUN --shards DIR --split test``.

    trajbench convert --source scenarionet DIR --time-grid native --out DIR

keeps the scenarios' own 10 Hz clock and lengths (nuScenes 21 + 60 points, Waymo
11 + 80) instead of the 2 Hz nuScenes keyframes.

    trajbench convert --source av2 ROOT --out DIR [--targets scored]

reads Argoverse 2 motion forecasting as it ships (``ROOT/{train,val,test}/<id>/``) on
its own time grid (0.1 s, 50 observed steps, 60 future).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.text import Text

from trajbench.cli.commands import options as o
from trajbench.converters.common import ConvertConfig, load_converter
from trajbench.converters.scenarionet import DEFAULT_MIN_DISPLACEMENT
from trajbench.core.sources import SOURCE_NAMES


def convert_source(
    source_path: Path,
    out: Path,
    *,
    source: str,
    version: str,
    splits: list[str],
    config: ConvertConfig,
    progress: bool,
    options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run the converter registered as ``source`` (:data:`trajbench.core.sources.SOURCES`);
    returns the manifest. Of ``options`` only those the converter declares
    (:attr:`~trajbench.converters.common.protocol.Converter.option_names`) are passed on."""
    converter = load_converter(source)
    console = Console(stderr=True)

    def log(message: str) -> None:
        if progress:
            console.print(Text(message, style="dim"), highlight=False)

    given = dict(options or {})
    return converter.convert(
        source_path,
        out,
        version=version,
        splits=splits,
        config=config,
        progress=progress,
        log=log,
        options={k: given[k] for k in converter.option_names if k in given},
    )


def register(app: typer.Typer) -> None:
    """Add ``convert`` to the app."""

    @app.command("convert")
    def convert_command(
        dataroot: Path = typer.Argument(
            ..., help="nuScenes dataroot (or ScenarioNet folder with --source scenarionet)."
        ),
        out: Path = typer.Option(
            ..., "--out", help="Output folder for shards, maps and manifest.json."
        ),
        version: str = typer.Option(
            "v1.0-trainval", "--version", help="nuScenes version folder: v1.0-trainval | v1.0-mini."
        ),
        split: list[str] = typer.Option(
            ["all"],
            "--split",
            help="mini_train | mini_val | train | train_val | val | all (the version's splits); repeatable. "
            "With --split-mode single: the name of the one split every scene goes to (e.g. test).",
        ),
        source: str = typer.Option(
            "nuscenes", "--source", help=f"Registered source: {' | '.join(SOURCE_NAMES)}."
        ),
        frame: str = typer.Option(
            "agent", "--frame", help="agent (heading along +y, as the devkit) | translate."
        ),
        lane_resolution: float = typer.Option(
            1.0, "--lane-resolution", help="Metres between centreline points."
        ),
        lane_segment_points: int = typer.Option(
            10, "--lane-segment-points", help="Points per lane segment."
        ),
        neighbor_radius: float = typer.Option(
            50.0, "--neighbor-radius", help="Neighbours within this many metres."
        ),
        scenes_per_shard: int = typer.Option(
            16, "--scenes-per-shard", help="Scenes per Parquet shard."
        ),
        workers: int = typer.Option(
            1, "--workers", help="Worker processes (shards are written in parallel)."
        ),
        no_progress: o.NoProgress = False,
        split_mode: str = typer.Option(
            "auto",
            "--split-mode",
            help="ScenarioNet: auto (official nuScenes split for nuScenes scenes, else seeded) | official | seeded "
            "| single (every scene in the one split named by --split, e.g. --split-mode single --split test).",
        ),
        val_fraction: float = typer.Option(
            0.25, "--val-fraction", help="ScenarioNet seeded split: share of scenes in val."
        ),
        split_seed: int = typer.Option(0, "--split-seed", help="ScenarioNet seeded split: seed."),
        select_fraction: float = typer.Option(
            0.0,
            "--select-fraction",
            help="ScenarioNet seeded split: share of scenes in the model-selection split train_val (0: none).",
        ),
        min_displacement: float = typer.Option(
            DEFAULT_MIN_DISPLACEMENT,
            "--min-displacement",
            help="ScenarioNet: a target must move this many metres over history + future (parked cars are left out).",
        ),
        include_sdc: bool = typer.Option(
            False, "--include-sdc", help="ScenarioNet: the ego as target and neighbour."
        ),
        time_grid: str = typer.Option(
            "nuscenes",
            "--time-grid",
            help="ScenarioNet: nuscenes (2 Hz keyframes, 5 + 12 points) | native (the source's 10 Hz and "
            "lengths by dataset: nuscenes 21 + 60, waymo 11 + 80, av2 50 + 60).",
        ),
        targets: str = typer.Option(
            "focal",
            "--targets",
            help="AV2: focal (the single-agent task) | scored (adds every scored track).",
        ),
    ) -> None:
        """Convert prediction samples to trajbench Parquet shards; print the per-split counts."""
        config = ConvertConfig(
            frame=frame,
            lane_resolution=lane_resolution,
            lane_segment_points=lane_segment_points,
            neighbor_radius=neighbor_radius,
            scenes_per_shard=scenes_per_shard,
            workers=workers,
        )
        source_options = {
            "split_mode": split_mode,
            "val_fraction": val_fraction,
            "split_seed": split_seed,
            "select_fraction": select_fraction,
            "min_displacement": min_displacement,
            "include_sdc": include_sdc,
            "time_grid": time_grid,
            "targets": targets,
        }
        manifest = convert_source(
            dataroot,
            out,
            source=source,
            version=version,
            splits=list(split),
            config=config,
            progress=not no_progress,
            options=source_options,
        )
        typer.echo(
            json.dumps(
                {
                    "out": str(out),
                    "splits": manifest["splits"],
                    "data_source": manifest.get("data_source"),
                },
                indent=2,
                sort_keys=True,
            )
        )
