"""`trajbench synth`: write a synthetic nuScenes dataroot (see :mod:`trajbench.converters.synthetic`)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from trajbench.converters.av2.synthetic import Av2SynthConfig, write_av2_dataset
from trajbench.converters.synthetic import (
    DENSITIES,
    STATS_FILE,
    density_config,
    write_dataroot_summary,
)
from trajbench.converters.synthetic.motion import add_motion_stats
from trajbench.core.errors import ConfigError
from trajbench.core.io import check_seed

FORMATS = ("nuscenes", "av2")


def register(app: typer.Typer) -> None:
    """Add ``synth`` to the app."""

    @app.command("synth")
    def synth(
        out: Path = typer.Argument(..., help="Dataroot folder to write (created if missing)."),
        scenes: int = typer.Option(
            6, "--scenes", help="Number of scenes (official nuScenes names)."
        ),
        seed: int = typer.Option(
            0, "--seed", help="Random seed; same seed -> byte-identical files."
        ),
        version: str = typer.Option(
            "v1.0-trainval", "--version", help="v1.0-trainval or v1.0-mini."
        ),
        overwrite: bool = typer.Option(
            False, "--overwrite", help="Replace a dataroot already in OUT."
        ),
        density: str = typer.Option(
            "light",
            "--density",
            help=f"{' | '.join(DENSITIES)}: light = few agents, small maps (fast, for tests); "
            "realistic = real trainval's ~35 annotations per keyframe and category mix on "
            "city maps covering the real canvases.",
        ),
        format_: str = typer.Option(
            "nuscenes",
            "--format",
            help="nuscenes (a dataroot the devkit loads) | av2 (AV2's motion-forecasting "
            "layout, ROOT/{train,val,test}/<id>/; --scenes is the train count, val and test "
            "get a third and a sixth of it).",
        ),
    ) -> None:
        """Write a synthetic nuScenes dataroot (tables, map expansion, prediction split) that the devkit loads."""
        check_seed(seed)
        if format_ not in FORMATS:
            raise ConfigError(f"--format must be one of {FORMATS}, got {format_!r}")
        if format_ == "av2":
            if out.exists() and any(out.iterdir()) and not overwrite:
                raise ConfigError(f"{out} is not empty; pass --overwrite to write into it")
            counts = write_av2_dataset(
                out,
                Av2SynthConfig(
                    train=scenes, val=max(1, scenes // 3), test=max(1, scenes // 6), seed=seed
                ),
            )
            Console().print(f"wrote a synthetic AV2-layout dataset to {out}: {counts}")
            return
        config = density_config(
            density, scenes=scenes, seed=seed, version=version, overwrite=overwrite
        )
        config.validate()
        console = Console()
        start = time.perf_counter()
        with Progress(
            TextColumn("synth"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
            transient=True,
        ) as bar:
            task = bar.add_task("scenes", total=scenes)
            written = write_dataroot_summary(
                out, config, progress=lambda done, _total: bar.update(task, completed=done)
            )
        s = written.summary
        console.print(
            f"wrote {s.version} synthetic dataroot to {out} in {time.perf_counter() - start:.1f} s: "
            f"{s.scenes} scenes, {s.samples} samples, {s.instances} instances, {s.annotations} annotations; "
            f"locations {', '.join(s.locations)}",
            highlight=False,
        )
        stats_path = out / STATS_FILE
        motion = add_motion_stats(out, s.version)
        if "error" in motion:
            console.print(f"motion statistics not measured: {motion['error']}", highlight=False)
        else:
            console.print(
                f"motion against the real nuScenes-mini scenes: {motion['within']} of "
                f"{motion['compared']} figures within {motion['tolerance']:.0%} "
                f"(constant-velocity 6 s error {motion['synthetic']['targets']['constant_velocity_fde_6s_m']['mean']:.1f} m, "
                f"real {motion['real']['targets']['constant_velocity_fde_6s_m']['mean']:.1f} m)",
                highlight=False,
            )
        if stats_path.is_file():
            stats = json.loads(stats_path.read_text())["synthetic"]
            console.print(
                f"density {density}: {stats['annotations_per_keyframe']:.1f} annotations per keyframe "
                f"(real trainval about 35), mean track {stats['mean_track_length_keyframes']:.1f} keyframes; "
                f"statistics in {stats_path}",
                highlight=False,
            )
        console.print(
            "prediction entries: "
            + ", ".join(f"{split} {n}" for split, n in s.prediction_entries.items()),
            highlight=False,
        )
