"""The few-shot study: nested seeded fractions of the training split, each evaluated on
the full reported split, Tables VII / VIII and the few-shot curves."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console

from trajbench import baselines, report
from trajbench.core.errors import ConfigError
from trajbench.data import nested_subset
from trajbench.eval import provenance as prov
from trajbench.eval.bootstrap import check_resamples
from trajbench.harness.options import fewshot_steps
from trajbench.harness.sweep import folds
from trajbench.harness.sweep.baseline_eval import BaselineResult, evaluate_baselines
from trajbench.harness.sweep.describe import make_provenance
from trajbench.harness.sweep.folds import FoldSettings
from trajbench.harness.sweep.runs import Runner, execute_groups, execute_runs
from trajbench.harness.sweep.settings import (
    VARIANT_LABELS,
    VARIANTS,
    RunResult,
    RunSpec,
    SweepSettings,
    split_size,
)
from trajbench.harness.sweep.study import (
    BootstrapSettings,
    SweepOutcome,
    _offroad_columns,
    _prepare,
    _published_columns,
    _stat,
    check_batches_fit,
    study_table,
    write_runs,
)
from trajbench.report import Column, Row, Table, tables


@dataclass
class FewshotConfig:
    settings: SweepSettings
    ratios: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5)
    variant: str = "full"
    include_full: bool = True
    budget: str = "equal"  # steps per ratio: "equal" (the full-data --steps) | "proportional"
    bootstrap: int = 1000  # resamples of every band (>= 100)
    bootstrap_seed: int = 0
    reference_baseline: str | None = "constant_velocity"  # drawn as a horizontal line
    folds: FoldSettings = field(default_factory=FoldSettings)  # --folds / --fold-seed


def _ratio_label(ratio: float) -> str:
    return f"{100 * ratio:g}%"


def fewshot_table(
    k: int,
    runs: Sequence[RunResult],
    ratios: Sequence[float],
    train_samples: Mapping[float, int | str],
    provenance: prov.Provenance,
    bootstrap: BootstrapSettings | None = None,
    extra_notes: Sequence[str] = (),
) -> Table:
    """Table VII (K=5) / VIII (K=10): one row per ratio, plus the 100 % reference.

    Measured columns as the ablation's (k = 1 and K, convergence), and the 95 %
    two-level bootstrap interval of minADE_K's mean (the band of the few-shot curve)."""
    boot = bootstrap or BootstrapSettings()
    published = report.published_fewshot(k)
    paper_full = report.published_full_result(k) or {}
    av2 = tables.has_av2_metrics(runs, k)
    keys = [*tables.metric_keys(k), *(tables.av2_metric_keys(k) if av2 else []), "offroad_rate"]
    rows: list[Row] = []
    extra_full = 1.0 not in ratios and any(r.spec.fraction == 1.0 and r.spec.k == k for r in runs)
    for ratio in [*ratios, *([1.0] if extra_full else [])]:
        chosen = [r for r in runs if r.spec.k == k and r.spec.fraction == ratio]
        if not chosen:
            continue
        paper = published.get(round(ratio, 6)) or (paper_full if ratio == 1.0 else {})
        label = _ratio_label(ratio) + (
            " (full data, reference)" if ratio == 1.0 and extra_full else ""
        )
        cells: dict[str, Any] = {
            "ratio": label,
            "train_samples": train_samples.get(ratio),
            "seeds": len(chosen),
            "converged": tables.converged_text(chosen),
            "paper_minADE": paper.get("minADE"),
            "paper_minFDE": paper.get("minFDE"),
            "paper_MR_endpoint": paper.get("MR"),
            f"ci_minADE_{k}": tables.mean_interval(
                chosen, f"minADE_{k}", boot.resamples, boot.seed
            ),
        }
        cells.update({m: tables.stat(chosen, m) for m in keys})
        rows.append(Row(cells, rank=not (ratio == 1.0 and extra_full)))
    columns = [
        Column("ratio", "Few-shot ratio", kind="text", group=""),
        Column(
            "train_samples",
            "Train samples",
            kind="text" if any(isinstance(n, str) for n in train_samples.values()) else "int",
            group="",
        ),
        Column("seeds", "Seeds", kind="int", group=""),
        Column("converged", "Converged", kind="text", group=""),
        *tables.metric_columns(k),
        *(tables.av2_metric_columns(k) if av2 else []),
        Column(
            f"ci_minADE_{k}", f"minADE_{k} [95% CI]", rf"minADE$_{{{k}}}$ [95\% CI]", rank=False
        ),
        *_offroad_columns(rows),
        *_published_columns(k),
    ]
    intervals = [r.cells.get(f"ci_minADE_{k}") for r in rows]
    number = {5: "VII", 10: "VIII"}.get(k)
    title = f"Few-shot study of Traj-LLM, K={k}" + (
        f" (the paper's Table {number})" if number else ""
    )
    split = next((r.report_split for r in runs if r.report_split), "the reported split")
    notes = [
        tables.MR_NOTE,
        *([tables.AV2_NOTE] if av2 else []),
        "Each ratio trains on a nested seeded subset of the training split (for one seed the "
        "smaller subset lies inside the larger) and is evaluated on the same full split.",
        "Measured: mean ± sample std over seeds. The full-data row is a reference, not ranked.",
        f"minADE_{k} [95% CI]: the mean over seeds and samples with its bootstrap interval "
        f"({tables.interval_scope(intervals, boot.resamples, boot.seed)}); the curves draw it "
        "as a band.",
        tables.CONVERGED_NOTE,
        "Published columns: the paper's numbers (nuScenes, 50 epochs; 100 %: its Table I/II).",
        *extra_notes,
    ]
    return study_table(
        f"fewshot_k{k}",
        title,
        columns,
        rows,
        provenance,
        notes,
        tables.offroad_note(tables.offroad_floor(runs), str(split)),
    )


def _fewshot_run_steps(settings: SweepSettings, fraction: float, budget: str) -> int | None:
    """A few-shot run's step budget (:func:`trajbench.harness.options.fewshot_steps`); None when it
    is the sweep's own, so the run is shared with the ablation's full-data runs."""
    steps = fewshot_steps(settings.steps, fraction, budget)
    return None if steps == settings.steps else steps


def _fewshot_specs(
    config: FewshotConfig, settings: SweepSettings, fractions: Sequence[float]
) -> list[RunSpec]:
    return [
        RunSpec("trajllm", config.variant, k, f, s, _fewshot_run_steps(settings, f, config.budget))
        for f in fractions
        for k in settings.ks
        for s in settings.seeds
    ]


def _train_samples(settings: SweepSettings, fractions: Sequence[float]) -> dict[float, int]:
    n_train = split_size(Path(settings.shards), str(settings.train_split))
    return {f: len(nested_subset(n_train, f, settings.seeds[0])) for f in fractions}


def run_fewshot(
    config: FewshotConfig, runner: Runner | None = None, console: Console | None = None
) -> SweepOutcome:
    """Train on nested seeded fractions of the training split, evaluate on the full val
    split, and write Tables VII/VIII and the curves for each K. With
    ``config.folds.count``: the same in every scene fold
    (:mod:`~trajbench.harness.sweep.folds`), the tables pooled over the folds."""
    console = console or Console()
    boot = BootstrapSettings(check_resamples(config.bootstrap), int(config.bootstrap_seed))
    plan = None
    if config.folds.count is not None:
        plan, fold_settings = folds.prepare_folds(config.settings, config.folds)
    settings, train_split, val_split = _prepare(config.settings)
    if config.variant not in VARIANTS:
        raise ConfigError(f"variant must be one of {VARIANTS}, got {config.variant!r}")
    ratios = tuple(config.ratios)
    if not ratios:
        raise ConfigError("no few-shot ratios given")
    for ratio in ratios:
        if not 0.0 < ratio <= 1.0:
            raise ConfigError(f"few-shot ratio {ratio:g} is outside (0, 1]")
    fractions = list(ratios) + ([1.0] if config.include_full and 1.0 not in ratios else [])
    extra = {"variant": VARIANT_LABELS[config.variant]}
    if plan is None:
        check_batches_fit(settings, fractions)  # before any run
        train_samples: Mapping[float, int | str] = _train_samples(settings, fractions)
        runs = execute_runs(_fewshot_specs(config, settings, fractions), settings, runner, console)
        n_train = split_size(Path(settings.shards), train_split)
        extra["subsets"] = f"nested, seeded by the run seed, of {n_train} {train_split} samples"
        provenance = make_provenance(settings, train_split, val_split, extra, runs=runs)
        reference = _fewshot_reference(config, settings, console, val_split)
        recorded = runs
        notes: list[str] = []
    else:
        prepared = [_prepare(s)[0] for s in fold_settings]
        for fold_setting in prepared:  # every fold checked before any run
            check_batches_fit(fold_setting, fractions)
        per_fold = [_train_samples(s, fractions) for s in prepared]
        train_samples = {
            f: "-".join(str(n) for n in sorted({c[f] for c in per_fold})) + " (per fold)"
            for f in fractions
        }
        for fold in plan.folds:
            console.print(fold.describe(), markup=False, highlight=False)
        groups = [(_fewshot_specs(config, s, fractions), s) for s in prepared]
        runs_by_fold = [
            folds.tag_runs(runs, fold)
            for runs, fold in zip(execute_groups(groups, runner, console), plan.folds, strict=True)
        ]
        references = [_fewshot_reference(config, s, console, str(s.val_split)) for s in prepared]
        out = Path(config.settings.out)
        runs = folds.pool_runs(runs_by_fold, out, plan)
        recorded = [r for fold_runs in runs_by_fold for r in fold_runs]
        extra["subsets"] = "nested, seeded by the run seed, of each fold's train split"
        extra.update(plan.provenance())
        provenance = make_provenance(settings, train_split, val_split, extra, runs=recorded)
        reference = folds.pool_baselines(references, out, plan) if all(references) else []
        notes = plan.notes()
    outcome = SweepOutcome(runs=list(recorded))
    tables_dir = Path(settings.out) / "tables"
    figures_dir = Path(settings.out) / "figures"
    for k in settings.ks:
        table = fewshot_table(
            k, runs, ratios, train_samples, provenance, bootstrap=boot, extra_notes=notes
        )
        outcome.tables[table.name] = report.write_table(table, tables_dir, columns=settings.columns)
        points = [
            _curve_point([x for x in runs if x.spec.k == k and x.spec.fraction == r], r, k, boot)
            for r in ratios
        ]
        full_runs = [x for x in runs if x.spec.k == k and x.spec.fraction == 1.0]
        full = {m: s for m in _CURVE_METRICS if (s := _stat(full_runs, f"{m}_{k}"))} or None
        base = next((b for b in reference if b.k == k), None)
        outcome.figures += report.fewshot_figure(
            k,
            points,
            full,
            report.published_fewshot(k) or None,
            report.published_full_result(k),
            provenance,
            figures_dir / f"fewshot_k{k}",
            reference=None
            if base is None
            else {
                m: base.metrics[f"{m}_{k}"] for m in _CURVE_METRICS if f"{m}_{k}" in base.metrics
            },
            reference_label=f"{base.label} (baseline)" if base is not None else "",
        )
    outcome.runs_file = Path(settings.out) / "fewshot_runs.json"
    write_runs(outcome.runs_file, recorded)
    return outcome


_CURVE_METRICS = ("minADE", "minFDE", "MR_endpoint")


def _curve_point(
    chosen: Sequence[RunResult], ratio: float, k: int, boot: BootstrapSettings
) -> report.CurvePoint:
    """Mean over seeds and the 95 % two-level bootstrap band for each curve metric."""
    values = {m: s for m in _CURVE_METRICS if (s := _stat(chosen, f"{m}_{k}"))}
    bands = {
        m: band
        for m in _CURVE_METRICS
        if (band := tables.mean_interval(chosen, f"{m}_{k}", boot.resamples, boot.seed))
    }
    return report.CurvePoint(ratio, values, bands)


def _fewshot_reference(
    config: FewshotConfig, settings: SweepSettings, console: Console, split: str
) -> list[BaselineResult]:
    """The few-shot curves' reference baseline on the reported split (none when not set
    or not registered)."""
    name = config.reference_baseline
    registry = getattr(baselines, "BASELINES", {})
    if not name or name not in registry:
        return []
    return evaluate_baselines((name,), settings, console, split=split)
