"""`trajbench demo`: a synthetic dataset (nuScenes-format or AV2-layout), its shards, the
ablation and the few-shot study with the ``tiny`` preset, qualitative figures and a
README of what was written."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console
from rich.markup import escape

from trajbench import report
from trajbench.core.errors import ConfigError
from trajbench.harness.options import TrainingOptions
from trajbench.harness.sweep.ablation import AblationConfig, run_ablation
from trajbench.harness.sweep.fewshot import FewshotConfig, run_fewshot
from trajbench.harness.sweep.model_options import describe as describe_model_options
from trajbench.harness.sweep.runs import Runner
from trajbench.harness.sweep.settings import SweepSettings, resolve_splits
from trajbench.harness.sweep.study import SweepOutcome
from trajbench.harness.sweep.synthetic import synthetic_av2_shards, synthetic_shards
from trajbench.schema import atomic_write_bytes
from trajllm.presets import get_preset


@dataclass
class DemoConfig:
    """`trajbench demo`: small enough for a few minutes on a laptop CPU.

    Synthetic dataroot (``scenes``, ``seed``) -> nuScenes converter (train, val) ->
    ablation (4 variants + LSTM + baselines, one seed) and few-shot (``ratios``, the
    100 % point reused from the ablation's full model) with the ``tiny`` preset and the
    offline pretrained MiniLM backbone -> tables, curves, a few qualitative figures.

    Budget: every trained run costs about the same, so the demo's wall time is about
    (runs per K x len(ks) x steps x batch) / (samples/s per process x jobs). With K = 5
    only (7 runs) and 200 steps of batch 8 it finishes in under 5 minutes on 2 cores;
    ``ks=(5, 10)`` doubles the training time (``trajbench demo --k 5 10``).

    ``source="av2"``: a synthetic AV2-layout dataset (``scenes`` train scenarios, a third
    as many in val, none in test) through the AV2 converter (the focal tracks, 0.1 s,
    50 + 60), studied at the K of :data:`DEMO_KS` (AV2's K = 6) with the ``av2`` study
    budget of the preset (:func:`demo_training`).
    """

    out: Path
    source: str = "nuscenes"
    scenes: int = 6
    seed: int = 0
    ks: tuple[int, ...] = (5,)
    ratios: tuple[float, ...] = (0.25, 0.5)
    training: TrainingOptions = field(default_factory=lambda: demo_training())
    jobs: int | None = None  # None: min(4, CPU count) processes of one thread each
    plots: int = 3
    progress: bool = True


DEMO_SOURCES = ("nuscenes", "av2")
DEMO_KS: dict[str, tuple[int, ...]] = {"nuscenes": (5,), "av2": (6,)}
DEMO_SCENES: dict[str, int] = {"nuscenes": 6, "av2": 48}
"""The demo's defaults per source: K (nuScenes' 5, AV2's 6) and the synthetic scenes
(nuScenes scenes of 20 s with many samples each; AV2 scenarios of one focal sample)."""


AV2_DEMO_STEPS = 100


def check_demo_source(source: str) -> str:
    """``source`` when it is one of :data:`DEMO_SOURCES`; ConfigError otherwise."""
    if source not in DEMO_SOURCES:
        raise ConfigError(f"--source must be one of {DEMO_SOURCES} for the demo, got {source!r}")
    return source


def demo_training(source: str = "nuscenes") -> TrainingOptions:
    """The demo's budget: the ``tiny`` preset's ``demo`` study (MiniLM, batch 8, 200
    steps, 16 agents / 48 lane segments; :mod:`trajllm.presets`); on AV2 the same with
    :data:`AV2_DEMO_STEPS` steps (its samples are four times as long: 50 + 60 points)."""
    study = dict(get_preset("tiny").study("demo"))
    if check_demo_source(source) == "av2":
        study["steps"] = AV2_DEMO_STEPS
    return TrainingOptions(preset="tiny", **study)


@dataclass
class DemoOutcome:
    shards: Path
    ablation: SweepOutcome
    fewshot: SweepOutcome
    figures: list[Path]
    summary: Path


def demo_data(config: DemoConfig, console: Console) -> Path:
    """The demo's synthetic dataset and shards (kept, and reused when rerun)."""
    from trajbench.converters.synthetic import SynthConfig

    kind = "AV2 scenarios" if check_demo_source(config.source) == "av2" else "scenes"

    def announce(step: str, path: Path) -> None:
        if step == "synthesize":
            console.print(
                f"[bold]1/4[/] synthesizing {config.scenes} {kind} (seed {config.seed}) -> {escape(str(path))}"
            )
        else:
            console.print(f"[bold]2/4[/] converting train and val -> {escape(str(path))}")

    if config.source == "av2":
        from trajbench.converters.av2.synthetic import Av2SynthConfig

        return synthetic_av2_shards(
            Path(config.out) / "data",
            Av2SynthConfig(
                train=config.scenes, val=max(1, config.scenes // 3), test=0, seed=config.seed
            ),
            ("train", "val"),
            progress=config.progress,
            reuse=True,
            announce=announce,
        )

    return synthetic_shards(
        Path(config.out) / "data",
        SynthConfig(scenes=config.scenes, seed=config.seed),
        ("train", "val"),
        progress=config.progress,
        reuse=True,
        announce=announce,
    )


def run_demo(
    config: DemoConfig, runner: Runner | None = None, console: Console | None = None
) -> DemoOutcome:
    """The whole pipeline on a synthetic default; returns where everything is."""
    console = console or Console()
    out = Path(config.out)
    shards = demo_data(config, console)
    jobs = config.jobs or max(1, min(4, os.cpu_count() or 1))
    settings = SweepSettings(
        shards=shards,
        out=out,
        training=config.training,
        ks=config.ks,
        seeds=(config.seed,),
        jobs=jobs,
        progress=config.progress,
    )
    console.print(
        f"[bold]3/4[/] ablation: 4 variants + LSTM x K={list(config.ks)}, {settings.steps} "
        f"steps, {jobs} parallel jobs; baselines on val"
    )
    ablation = run_ablation(AblationConfig(settings=settings), runner, console)
    console.print(f"[bold]4/4[/] few-shot: ratios {list(config.ratios)} (+ 100 % reused)")
    fewshot = run_fewshot(FewshotConfig(settings=settings, ratios=config.ratios), runner, console)

    figures: list[Path] = []
    full = [r for r in ablation.runs if r.spec.model == "trajllm" and r.spec.variant == "full"]
    if config.plots and full:
        run_dir = Path(full[0].run_dir)
        split = str(settings.val_split or resolve_splits(settings).report)
        if (run_dir / f"predictions_{split}.parquet").is_file():
            for scene in report.qualitative_scenes(run_dir, split, config.plots, seed=config.seed):
                stem = out / "figures" / "qualitative" / report.safe_file_name(scene.sample_id)
                figures += report.sample_figure(scene, stem)
    summary = out / "README.md"
    lines = [
        "# trajbench demo results",
        "",
        f"Synthetic {'AV2-layout' if config.source == 'av2' else 'nuScenes-format'} data "
        f"({config.scenes} {'train scenarios' if config.source == 'av2' else 'scenes'}, "
        f"seed {config.seed}), preset "
        f"{config.training.preset}, backbone {config.training.backbone}, {settings.steps} "
        f"optimizer steps, K = {list(config.ks)}"
        + (
            f", Traj-LLM model options {describe_model_options(config.training.model_options)}"
            if config.training.model_options
            else ""
        )
        + ". These numbers "
        "show the pipeline working; they are not the paper's (see the published columns).",
        "",
        f"Reproduce: `trajbench demo --source {config.source} --out {out}` "
        "(finished runs are reused).",
        "",
        "## Files",
        "",
    ]
    for path in [*ablation.paths(), *fewshot.paths(), *figures]:
        lines.append(f"- `{path.relative_to(out) if path.is_relative_to(out) else path}`")
    atomic_write_bytes(summary, ("\n".join(lines) + "\n").encode())
    return DemoOutcome(shards, ablation, fewshot, figures, summary)
