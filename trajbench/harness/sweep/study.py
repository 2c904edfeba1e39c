"""What the ablation and the few-shot study share: preparing the settings (splits and
budget pinned, batches checked), the table parts, every run's metrics file, and the
outcome with its summary."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from rich.console import Console
from rich.markup import escape

from trajbench.core.errors import ConfigError
from trajbench.data import nested_subset
from trajbench.eval import provenance as prov
from trajbench.harness.sweep.baseline_eval import BaselineResult
from trajbench.harness.sweep.describe import backbone_text
from trajbench.harness.sweep.settings import (
    _OFFROAD_KEYS,
    METRICS,
    RunResult,
    SweepSettings,
    resolve_splits,
    split_size,
)
from trajbench.report import Column, Row, Stat, Table, tables
from trajbench.schema import atomic_write_bytes, atomic_write_json


def _stat(results: Iterable[RunResult], metric: str) -> Stat | None:
    return tables.stat(results, metric)


def _published_columns(k: int) -> list[Column]:
    return [
        Column(
            "paper_minADE", f"paper minADE_{k}", rf"minADE$_{{{k}}}$", group="published", decimals=2
        ),
        Column(
            "paper_minFDE", f"paper minFDE_{k}", rf"minFDE$_{{{k}}}$", group="published", decimals=2
        ),
        Column(
            "paper_MR_endpoint",
            f"paper MR_{k} (endpoint)",
            rf"MR$_{{{k}}}^{{\mathrm{{end}}}}$",
            group="published",
            decimals=2,
        ),
    ]


MODEL_OPTIONS_NOTE = (
    "Model options beyond the paper ({options}): on every Traj-LLM row, over the preset's "
    "base values and the variant (the preset's own defaults and --model-option); the "
    "baselines are trained and evaluated without them (the LSTM + CV anchor row is "
    "anchored by its model)."
)

GROUPS = {"measured": "this project (measured)", "published": "paper (published, nuScenes val)"}


@dataclass(frozen=True)
class BootstrapSettings:
    """Resamples and generator seed of every interval in a sweep's tables and curves."""

    resamples: int = 1000
    seed: int = 0


def study_table(
    name: str,
    title: str,
    columns: list[Column],
    rows: list[Row],
    provenance: prov.Provenance,
    notes: list[str],
    offroad_note: str | None,
    last_notes: Sequence[str] = (),
) -> Table:
    """A study's :class:`~trajbench.report.Table` (label ``tab:<name>``, the sweep's
    groups): ``notes``, then ``offroad_note`` when the table has the off-road column,
    then the model options' note when the provenance names some, then ``last_notes``."""
    if offroad_note and any(c.key == "offroad_rate" for c in columns):
        notes = [*notes, offroad_note]
    options = provenance.extra.get(prov.MODEL_OPTIONS_KEY, "none")
    if options != "none":
        notes = [*notes, MODEL_OPTIONS_NOTE.format(options=options)]
    return Table(
        name=name,
        title=title,
        columns=columns,
        rows=rows,
        provenance=provenance,
        notes=[*notes, *last_notes],
        label=f"tab:{name}",
        groups=GROUPS,
    )


def _offroad_columns(rows: Sequence[Row]) -> list[Column]:
    if not any(r.cells.get("offroad_rate") is not None for r in rows):
        return []
    return [Column("offroad_rate", "Off-road", "Off-road", rank=False)]


def write_runs(
    path: Path, runs: Sequence[RunResult], baselines: Sequence[BaselineResult] = ()
) -> None:
    """Every run's metrics per seed (k = 1 and K), with its convergence flag,
    checkpoint-selection split and reported checkpoint (selected | last), and in a
    scene-fold sweep its fold and the fold's scenes, as JSON and CSV (``path`` with .json
    and .csv)."""
    records = [
        {
            **asdict(r.spec),
            "run_dir": r.run_dir,
            "reused": r.reused,
            "converged": r.converged,
            "selection_split": r.selection_split,
            "report_split": r.report_split,
            "checkpoint": r.checkpoint,
            **({"fold": r.fold, "fold_scenes": r.fold_scenes} if r.fold is not None else {}),
            **r.metrics,
        }
        for r in runs
    ]
    folds = any(r.fold is not None for r in runs)
    records += [
        {
            "model": b.name,
            "variant": "baseline",
            "k": b.k,
            "fraction": 1.0,
            "seed": None,
            "run_dir": None,
            "reused": None,
            **b.metrics,
        }
        for b in baselines
    ]
    atomic_write_json(path.with_suffix(".json"), records)
    buffer = io.StringIO()
    ks = sorted({1, *(int(r["k"]) for r in records)})
    metric_keys = [f"{m}_{k}" for k in ks for m in METRICS]
    keys = [
        "model",
        "variant",
        "k",
        "fraction",
        "seed",
        *(["fold", "fold_scenes"] if folds else []),
        "converged",
        "selection_split",
        "report_split",
        "checkpoint",
        *metric_keys,
        *_OFFROAD_KEYS,
        "run_dir",
        "reused",
    ]
    writer = csv.DictWriter(buffer, fieldnames=keys, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(records)
    atomic_write_bytes(path.with_suffix(".csv"), buffer.getvalue().encode())


@dataclass
class SweepOutcome:
    tables: dict[str, dict[str, Path]] = field(default_factory=dict)
    figures: list[Path] = field(default_factory=list)
    runs: list[RunResult] = field(default_factory=list)
    runs_file: Path | None = None

    def paths(self) -> list[Path]:
        out = [p for formats in self.tables.values() for p in formats.values()] + list(self.figures)
        return out + (
            [self.runs_file.with_suffix(".json"), self.runs_file.with_suffix(".csv")]
            if self.runs_file
            else []
        )


def _prepare(settings: SweepSettings) -> tuple[SweepSettings, str, str]:
    """Validate, resolve the splits and pin them (and the preset's budget) in a copy of the
    settings, so every run and every baseline sees the same ones. Returns (settings,
    train split, report split). Bad options, a missing or overlapping selection split, a
    train split smaller than one batch: ConfigError before any run."""
    settings.validate()
    backbone_text(settings)  # an unknown preset or backbone fails here, before any run
    splits = resolve_splits(settings)
    training = replace(
        settings.training.resolved(),
        train_split=splits.train,
        select_split=splits.select if splits.select is not None else "none",
        report_split=splits.report,
    )
    if training.early_stopping_patience is not None and splits.select is None:
        raise ConfigError(
            f"--early-stopping-patience needs a selection split; {settings.shards} has none"
        )
    settings = replace(settings, training=training)
    check_batches_fit(settings, (1.0,))
    return settings, splits.train, splits.report


def check_batches_fit(settings: SweepSettings, fractions: Iterable[float]) -> None:
    """ConfigError when a fraction's subset of the train split (for any seed) is smaller
    than one batch."""
    train_split = str(settings.train_split)
    n_train = split_size(Path(settings.shards), train_split)
    batch = settings.batch_size
    for fraction in fractions:
        used = min(len(nested_subset(n_train, fraction, seed)) for seed in settings.seeds)
        if used < batch:
            raise ConfigError(
                f"ratio {fraction:g} of {train_split} is {used} samples, fewer than one batch "
                f"({batch}); drop the ratio or lower --batch-size"
            )


def print_outcome(outcome: SweepOutcome, console: Console, out: Path) -> None:
    """A short summary: the Markdown tables and where every file is."""
    for formats in outcome.tables.values():
        if "md" in formats:
            console.print(formats["md"].read_text(), markup=False, highlight=False, soft_wrap=True)
    reused = sum(r.reused for r in outcome.runs)
    console.print(
        f"{len(outcome.runs)} runs ({reused} reused from earlier). Results in {escape(str(out))}:"
    )
    for path in outcome.paths():
        console.print(f"  {path}", markup=False, highlight=False, soft_wrap=True)
