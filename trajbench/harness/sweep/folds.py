"""Scene-fold cross-validation for the ablation and the few-shot study (``--folds N``).

Plan (:func:`plan_folds`). The scenes of the sweep's train, selection and report splits
(``scene_name`` of every sample; a sample in two of them is refused; the shards' own
selection split counts even with ``--select-split none``) are sorted by name
and permuted with ``numpy.random.default_rng(fold_seed).permutation``; the permuted list
is cut into N folds with ``numpy.array_split`` (sizes differ by at most one). Fold f
reports on its own scenes and trains on every other scene; with selection (unless
``--select-split none``) one of those training scenes is held apart to select the
checkpoint: the first scene, in permuted order, of fold (f + 1) mod N. So with folds of
equal size every scene is reported once and selects once.

Data (:func:`write_fold_shards`). Each fold gets a shard folder
``OUT/folds/fold-<f>/shards`` with the splits ``train``, ``train_val`` (the selection
scene; absent without selection) and ``val`` (the fold's scenes), the source's maps, and
a manifest that records the fold (``scene_fold``). It is written once and reused while
its record matches (the runs then resume, as in every sweep); a folder from another
plan is written again.

Runs. Fold f's runs live under ``OUT/folds/fold-<f>/`` as an ordinary sweep of that
folder (``runs/``, ``baselines/``), so their settings hash names the fold.

Pooling (:func:`pool_runs`, :func:`pool_baselines`). The same run spec of every fold
becomes one row: its per-sample errors are the folds' ``per_sample_val.parquet`` put
together (each sample once, with its ``scene_name`` and ``fold``), written to
``OUT/pooled/``; its metrics are the sample-weighted means of the folds' metrics, which
equal the means over the pooled samples. The tables' intervals then resample the scenes
(:mod:`trajbench.eval.bootstrap`).
"""

from __future__ import annotations

import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from trajbench import report, schema
from trajbench.core.errors import ConfigError, DataError
from trajbench.eval.evaluation import read_per_sample, write_parquet
from trajbench.harness.options import NO_SELECTION
from trajbench.harness.sweep.baseline_eval import BaselineResult
from trajbench.harness.sweep.settings import RunResult, SweepSettings, resolve_splits
from trajbench.schema.manifest import Manifest

FOLD_SPLITS = {"train": "train", "select": "train_val", "report": "val"}
FOLD_RECORD = "scene_fold"  # the manifest field of a fold's shard folder


@dataclass(frozen=True)
class FoldSettings:
    """``--folds`` (None: no cross-validation, the shards' own splits) and ``--fold-seed``."""

    count: int | None = None
    seed: int = 0


@dataclass(frozen=True)
class Fold:
    """One fold: the scenes it reports on, the one that selects (None: no selection), the
    ones it trains on, and the sample count of each part."""

    index: int
    report: tuple[str, ...]
    select: str | None
    train: tuple[str, ...]
    samples: Mapping[str, int]  # "train" / "select" / "report" -> samples

    def describe(self) -> str:
        """``fold 0: reports scene-a, scene-b (120 samples); selects on scene-c (85);
        trains on 5 scenes (600)``."""
        select = (
            f"selects on {self.select} ({self.samples['select']})"
            if self.select
            else "no selection (last checkpoint)"
        )
        return (
            f"fold {self.index}: reports {', '.join(self.report)} ({self.samples['report']} "
            f"samples); {select}; trains on {len(self.train)} scenes ({self.samples['train']})"
        )

    def membership(self) -> str:
        """The runs CSV's ``fold_scenes``: ``report a b; select c; train d e f``."""
        select = self.select or "none"
        return f"report {' '.join(self.report)}; select {select}; train {' '.join(self.train)}"

    def to_json(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "report": list(self.report),
            "select": self.select,
            "train": list(self.train),
            "samples": dict(self.samples),
        }


@dataclass(frozen=True)
class FoldPlan:
    folds: tuple[Fold, ...]
    seed: int
    scene_samples: Mapping[str, int]
    source_splits: tuple[str, ...]

    @property
    def scenes(self) -> int:
        return len(self.scene_samples)

    def provenance(self) -> dict[str, str]:
        """The provenance lines that name the folds and the scene count."""
        samples = sum(self.scene_samples.values())
        selection = (
            "selects its checkpoint on one held-apart training scene"
            if self.folds[0].select
            else "reports its last checkpoint (no selection)"
        )
        return {
            "evaluation": (
                f"scene-fold cross-validation: {len(self.folds)} folds of the {self.scenes} "
                f"scenes of {' + '.join(self.source_splits)} (fold seed {self.seed}); each fold "
                f"trains on the other scenes, {selection} and is reported on its own scenes; "
                f"the tables pool the folds' per-sample errors, every scene reported once "
                f"({samples} samples), and the intervals resample the {self.scenes} scenes"
            ),
            "folds": " | ".join(f.describe() for f in self.folds),
            "train split": "per fold: train (the training scenes less the selection scene)",
            "reported split": f"per fold: val (its own scenes); pooled: {samples} samples",
            "checkpoint selection": (
                "per fold: the best checkpoint on its held-apart selection scene (train_val)"
                if self.folds[0].select
                else "per fold: the last checkpoint (no selection split)"
            ),
        }

    def notes(self) -> list[str]:
        """The table note of a pooled table."""
        return [
            f"Scene folds: {len(self.folds)} folds of the {self.scenes} scenes; every row is "
            f"pooled over the folds, each scene reported once by the fold that did not train "
            "on it (the provenance names the folds). Converged 'yes' only when every fold's "
            "run converged; the runs file has each fold's run."
        ]


def _source_splits(settings: SweepSettings, selection: bool) -> tuple[str, ...]:
    """The train, selection and report splits whose scenes the folds share; without
    selection in the folds the shards' selection split (``train_val`` where listed)
    still gives its scenes."""
    if not selection:
        settings = replace(settings, training=replace(settings.training, select_split=None))
    splits = resolve_splits(settings)
    names = [splits.train, *([splits.select] if splits.select else []), splits.report]
    return tuple(dict.fromkeys(names))


def _scene_table(shards: Path, splits: Sequence[str]) -> pa.Table:
    tables = [schema.read_split(shards, split) for split in splits]
    table = pa.concat_tables(tables, promote_options="none")
    ids = table.column("sample_id").to_pylist()
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise DataError(
            f"{shards}: sample {dup!r} is in more than one of {', '.join(splits)}; "
            "scene folds need each sample once"
        )
    return table


def plan_folds(
    settings: SweepSettings, folds: FoldSettings, table: pa.Table | None = None
) -> FoldPlan:
    """The folds of the module docstring; ConfigError (one line, before any training) for
    fewer than 2 folds, more folds than scenes, or a fold whose training part has no scene
    left for selection."""
    count = folds.count
    if count is None or isinstance(count, bool) or int(count) != count or count < 2:
        raise ConfigError(f"--folds must be an integer >= 2, got {count!r}")
    selection = settings.training.select_split != NO_SELECTION
    splits = _source_splits(settings, selection)
    shards = Path(settings.shards)
    if table is None:
        table = _scene_table(shards, splits)
    names = table.column("scene_name").to_pylist()
    scene_samples = {s: names.count(s) for s in sorted(set(names))}
    scenes = sorted(scene_samples)
    if count > len(scenes):
        raise ConfigError(
            f"--folds {count}: {shards} has only {len(scenes)} scenes in "
            f"{' + '.join(splits)}; use at most {len(scenes)} folds"
        )
    order = [scenes[i] for i in np.random.default_rng(folds.seed).permutation(len(scenes))]
    parts = [tuple(str(s) for s in part) for part in np.array_split(np.array(order), count)]
    plan: list[Fold] = []
    for f, report_scenes in enumerate(parts):
        rest = [s for s in order if s not in report_scenes]
        select = None
        if selection:
            if len(rest) < 2:
                raise ConfigError(
                    f"--folds {count}: fold {f} trains on {len(rest)} scene ({', '.join(rest)}) "
                    "and has none left for selection; use fewer folds or --select-split none"
                )
            select = parts[(f + 1) % count][0]
        train = tuple(s for s in rest if s != select)
        samples = {
            "train": sum(scene_samples[s] for s in train),
            "select": scene_samples[select] if select else 0,
            "report": sum(scene_samples[s] for s in report_scenes),
        }
        plan.append(Fold(f, report_scenes, select, train, samples))
    return FoldPlan(tuple(plan), int(folds.seed), scene_samples, splits)


def fold_dir(out: Path, fold: Fold) -> Path:
    return Path(out) / "folds" / f"fold-{fold.index}"


def _fold_record(plan: FoldPlan, fold: Fold, source: Path, manifest: Manifest) -> dict[str, Any]:
    return {
        **fold.to_json(),
        "folds": len(plan.folds),
        "fold_seed": plan.seed,
        "source": str(Path(source).resolve()),
        "source_splits": list(plan.source_splits),
        "source_fingerprint": manifest.fingerprint,
    }


def write_fold_shards(settings: SweepSettings, plan: FoldPlan, table: pa.Table) -> list[Path]:
    """Every fold's shard folder (module docstring); returns them in fold order."""
    source = Path(settings.shards)
    manifest = Manifest.read(source)
    scenes = table.column("scene_name")
    out: list[Path] = []
    for fold in plan.folds:
        root = fold_dir(Path(settings.out), fold) / "shards"
        record = _fold_record(plan, fold, source, manifest)
        existing = Manifest.read_existing(root) if (root / "manifest.json").is_file() else None
        if existing is not None and existing.extra.get(FOLD_RECORD) == record:
            out.append(root)
            continue
        tmp = root.with_name(root.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        parts = {
            "train": fold.train,
            "select": (fold.select,) if fold.select else (),
            "report": fold.report,
        }
        counts: dict[str, Any] = {}
        entries: dict[str, Any] = {}
        for role, members in parts.items():
            if not members:
                continue
            split = FOLD_SPLITS[role]
            rows = table.filter(pc.is_in(scenes, value_set=pa.array(list(members))))
            rows = rows.set_column(
                rows.schema.get_field_index("split"),
                rows.schema.field("split"),
                pa.array([split] * rows.num_rows, pa.string()),
            )
            path = tmp / split / "shard-00000.parquet"
            path.parent.mkdir(parents=True, exist_ok=True)
            with schema.atomic_path(path) as partial:
                pq.write_table(rows, partial, compression="zstd")
            counts[split] = {"samples": rows.num_rows, "shards": 1}
            entries[split] = [schema.shard_record(path)]
        if (source / "maps").is_dir():
            shutil.copytree(source / "maps", tmp / "maps")
        fields = {"splits": counts, "shards": entries, FOLD_RECORD: record}
        manifest.with_fields(fields, tmp / "manifest.json").write(tmp)
        shutil.rmtree(root, ignore_errors=True)
        tmp.rename(root)
        out.append(root)
    return out


def fold_settings(
    settings: SweepSettings, plan: FoldPlan, fold: Fold, shards: Path
) -> SweepSettings:
    """The sweep settings of one fold: its shard folder and output folder, and its splits."""
    training = replace(
        settings.training,
        train_split=FOLD_SPLITS["train"],
        select_split=FOLD_SPLITS["select"] if fold.select else NO_SELECTION,
        report_split=FOLD_SPLITS["report"],
    )
    return replace(
        settings, shards=shards, out=fold_dir(Path(settings.out), fold), training=training
    )


def prepare_folds(
    settings: SweepSettings, folds: FoldSettings
) -> tuple[FoldPlan, list[SweepSettings]]:
    """Plan the folds, write their shard folders, and every fold's settings (unprepared)."""
    settings.validate()
    selection = settings.training.select_split != NO_SELECTION
    table = _scene_table(Path(settings.shards), _source_splits(settings, selection))
    plan = plan_folds(settings, folds, table)
    roots = write_fold_shards(settings, plan, table)
    return plan, [
        fold_settings(settings, plan, f, r) for f, r in zip(plan.folds, roots, strict=True)
    ]


def tag_runs(runs: Sequence[RunResult], fold: Fold) -> list[RunResult]:
    """The runs of one fold with their fold membership (for the runs CSV)."""
    return [replace(r, fold=fold.index, fold_scenes=fold.membership()) for r in runs]


def _pooled_frame(paths: Sequence[str | None], where: str) -> pd.DataFrame | None:
    if any(p is None or not Path(p).is_file() for p in paths):
        return None
    frames = []
    for index, path in enumerate(paths):
        frame = read_per_sample(str(path)).copy()
        if "scene_name" not in frame.columns:
            raise DataError(f"{path}: no scene_name column; evaluate the run again")
        frame["fold"] = index
        frames.append(frame)
    pooled = pd.concat(frames)
    if pooled.index.has_duplicates:
        dup = pooled.index[pooled.index.duplicated()][0]
        raise DataError(f"{where}: sample {dup!r} is reported by two folds")
    return pooled


def _pooled_metrics(parts: Sequence[tuple[Mapping[str, float], int]]) -> dict[str, float]:
    """Sample-weighted means of the metrics every part has (= means over pooled samples)."""
    keys = set.intersection(*(set(m) for m, _ in parts)) if parts else set()
    total = sum(n for _, n in parts)
    return {key: sum(float(m[key]) * n for m, n in parts) / total for key in sorted(keys)}


def _all_or_none(flags: Sequence[bool | str | None]) -> bool | str | None:
    """None when a fold's flag is unknown; a fold's text flag (too short to tell) when
    any fold has one; else whether every fold converged."""
    if any(f is None for f in flags):
        return None
    texts = [f for f in flags if isinstance(f, str)]
    return texts[0] if texts else all(bool(f) for f in flags)


def pool_runs(
    runs_by_fold: Sequence[Sequence[RunResult]], out: Path, plan: FoldPlan
) -> list[RunResult]:
    """One :class:`RunResult` per spec from the same spec of every fold (module docstring);
    ``converged`` is True only when every fold's run converged."""
    pooled: list[RunResult] = []
    by_spec = [{r.spec: r for r in runs} for runs in runs_by_fold]
    for spec in [r.spec for r in runs_by_fold[0]]:
        parts = [fold_runs[spec] for fold_runs in by_spec]
        name = Path(parts[0].run_dir).name
        frame = _pooled_frame([p.per_sample for p in parts], f"pooled {name}")
        path = Path(out) / "pooled" / "runs" / name / "per_sample_val.parquet"
        sizes = [plan.folds[i].samples["report"] for i in range(len(parts))]
        if frame is not None:
            write_parquet(frame, path)
            sizes = [int((frame["fold"] == i).sum()) for i in range(len(parts))]
        pooled.append(
            RunResult(
                spec=spec,
                run_dir=str(path.parent),
                metrics=_pooled_metrics(
                    [(p.metrics, n) for p, n in zip(parts, sizes, strict=True)]
                ),
                reused=all(p.reused for p in parts),
                trainable_parameters=parts[0].trainable_parameters,
                per_sample=str(path) if frame is not None else None,
                converged=_all_or_none([p.converged for p in parts]),
                selection_split=parts[0].selection_split,
                report_split=f"the {plan.scenes} scenes, each reported by its own fold",
                checkpoint=parts[0].checkpoint,
            )
        )
    return pooled


def pool_baselines(
    baselines_by_fold: Sequence[Sequence[BaselineResult]], out: Path, plan: FoldPlan
) -> list[BaselineResult]:
    """The baselines of every fold as one result each (name and K), pooled like the runs."""
    pooled: list[BaselineResult] = []
    for first in baselines_by_fold[0]:
        parts = [
            next(b for b in fold if b.name == first.name and b.k == first.k)
            for fold in baselines_by_fold
        ]
        file = f"{report.safe_file_name(first.name)}-k{first.k}.per_sample.parquet"
        path = Path(out) / "pooled" / "baselines" / file
        frame = _pooled_frame([p.per_sample for p in parts], f"pooled {first.name}")
        sizes = [f.samples["report"] for f in plan.folds]
        if frame is not None:
            write_parquet(frame, path)
            sizes = [int((frame["fold"] == i).sum()) for i in range(len(parts))]
        metrics = _pooled_metrics([(p.metrics, n) for p, n in zip(parts, sizes, strict=True)])
        pooled.append(
            replace(first, metrics=metrics, per_sample=str(path) if frame is not None else None)
        )
    return pooled


__all__ = [
    "FOLD_SPLITS",
    "Fold",
    "FoldPlan",
    "FoldSettings",
    "fold_dir",
    "fold_settings",
    "plan_folds",
    "pool_baselines",
    "pool_runs",
    "prepare_folds",
    "tag_runs",
    "write_fold_shards",
]
