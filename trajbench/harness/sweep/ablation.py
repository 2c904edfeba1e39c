"""The ablation study: every variant x K x seed (+ the learned baselines) trained and
evaluated, the other baselines on the same split, and Tables V / VI."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console

from trajbench import report
from trajbench.core.errors import ConfigError
from trajbench.eval import provenance as prov
from trajbench.eval.bootstrap import Interval, check_resamples
from trajbench.harness.experiment.models import is_plugin
from trajbench.harness.sweep import folds
from trajbench.harness.sweep.baseline_eval import (
    BaselineResult,
    _check_baselines,
    default_baselines,
    evaluate_baselines,
)
from trajbench.harness.sweep.describe import make_provenance, trainable_parameters
from trajbench.harness.sweep.folds import FoldSettings
from trajbench.harness.sweep.runs import Runner, execute_groups, execute_runs
from trajbench.harness.sweep.settings import (
    DEFAULT_LEARNED_BASELINES,
    LEARNED_BASELINE_LABELS,
    LEARNED_BASELINES,
    VARIANT_LABELS,
    VARIANT_PARTS,
    VARIANTS,
    RunResult,
    RunSpec,
    SweepSettings,
)
from trajbench.harness.sweep.study import (
    BootstrapSettings,
    SweepOutcome,
    _offroad_columns,
    _prepare,
    _published_columns,
    study_table,
    write_runs,
)
from trajbench.report import Column, Row, Table, tables


@dataclass
class AblationConfig:
    settings: SweepSettings
    variants: tuple[str, ...] = VARIANTS
    baselines: tuple[str, ...] | None = None  # None: every registered baseline
    learned_baselines: tuple[str, ...] = DEFAULT_LEARNED_BASELINES
    bootstrap: int = 1000  # resamples of every interval (>= 100)
    bootstrap_seed: int = 0
    folds: FoldSettings = field(default_factory=FoldSettings)  # --folds / --fold-seed


def ablation_table(
    k: int,
    runs: Sequence[RunResult],
    baselines: Sequence[BaselineResult],
    parameters: Mapping[str, int | None],
    provenance: prov.Provenance,
    variants: Sequence[str] = VARIANTS,
    bootstrap: BootstrapSettings | None = None,
    extra_notes: Sequence[str] = (),
) -> Table:
    """Table V (K=5) / VI (K=10): variants, the learned baselines, then the others.

    Measured columns: minADE / minFDE / MR_k (nuScenes) / MR_k (endpoint) at k = 1 and
    K (mean ± std over seeds), the convergence flag, minADE_1 and minADE_K with their
    95 % bootstrap intervals, and for every row but Traj-LLM ``Δ vs Traj-LLM [95% CI]``
    of minADE_1, minADE_K and minFDE_K: the paired bootstrap of
    :func:`trajbench.eval.bootstrap.paired_bootstrap` (scenes, samples within them and
    seeds where the per-sample metrics record scenes; seeds paired by value, samples by
    id; a baseline's one deterministic row is broadcast over the seeds), marked with a
    dagger where the interval excludes zero; beside scene-level ones, the sample-level
    interval of Δ minADE_K as a labelled secondary column. Off-road (with its ground-truth floor in
    the notes) when the data has maps. Then the paper's published numbers."""
    boot = bootstrap or BootstrapSettings()
    published = report.published_ablation(k)
    published_params = report.published_parameters()
    full_runs = [
        r for r in runs if r.spec.model == "trajllm" and r.spec.variant == "full" and r.spec.k == k
    ]

    def deltas(chosen: Sequence[Any]) -> dict[str, Any]:
        cells: dict[str, Any] = {
            f"ci_minADE_{kk}": tables.mean_interval(
                chosen, f"minADE_{kk}", boot.resamples, boot.seed
            )
            for kk in sorted({1, k})
        }
        if not full_runs or chosen is full_runs:
            return cells
        for key in sorted({"minADE_1", f"minADE_{k}", f"minFDE_{k}"}):
            cells[f"delta_{key}"] = tables.delta_interval(
                chosen, full_runs, key, boot.resamples, boot.seed
            )
        cells[f"delta_minADE_{k}_samples"] = tables.delta_interval(
            chosen, full_runs, f"minADE_{k}", boot.resamples, boot.seed, level="samples"
        )
        return cells

    av2 = tables.has_av2_metrics(runs, k)
    keys = [*tables.metric_keys(k), *(tables.av2_metric_keys(k) if av2 else []), "offroad_rate"]
    rows: list[Row] = []
    for variant in variants:
        chosen = [
            r
            for r in runs
            if r.spec.model == "trajllm" and r.spec.variant == variant and r.spec.k == k
        ]
        if not chosen:
            continue
        paper = published.get(variant, {})
        cells: dict[str, Any] = {
            "model": VARIANT_LABELS[variant],
            **VARIANT_PARTS[variant],
            "params": parameters.get(variant),
            "seeds": len(chosen),
            "converged": tables.converged_text(chosen),
            "paper_minADE": paper.get("minADE"),
            "paper_minFDE": paper.get("minFDE"),
            "paper_MR_endpoint": paper.get("MR"),
            "paper_params": published_params.get(variant),
        }
        cells.update({m: tables.stat(chosen, m) for m in keys})
        cells.update(deltas(full_runs if variant == "full" else chosen))
        rows.append(Row(cells))
    for model in sorted({r.spec.model for r in runs if r.spec.model != "trajllm"}):
        chosen = [r for r in runs if r.spec.model == model and r.spec.k == k]
        cells = {
            "model": LEARNED_BASELINE_LABELS.get(model, f"{model} (plug-in)"),
            "llm": False,
            "lora": False,
            "lane": False,
            "params": chosen[0].trainable_parameters if chosen else None,
            "seeds": len(chosen),
            "converged": tables.converged_text(chosen),
        }
        cells.update({m: tables.stat(chosen, m) for m in keys})
        cells.update(deltas(chosen))
        rows.append(Row(cells))
    for base in (b for b in baselines if b.k == k):
        if base.oracle:
            label = (
                f"{base.label} (not ranked)"
                if "oracle" in base.label
                else f"{base.label} (oracle, not ranked)"
            )
        else:
            label = f"{base.label} (baseline)"
        cells = {
            "model": label,
            "llm": False,
            "lora": False,
            "lane": False,
            "params": 0,
            "seeds": None,
            "converged": None,
        }
        cells.update({m: base.metrics.get(m) for m in keys})
        cells.update(deltas([base]))
        rows.append(Row(cells, rank=not base.oracle))
    main_intervals = [
        v
        for r in rows
        for key, v in r.cells.items()
        if isinstance(v, Interval) and not key.endswith("_samples")
    ]
    scene_level = any(v.scenes for v in main_intervals)
    scope = tables.interval_scope(main_intervals, boot.resamples, boot.seed)
    columns = [
        Column("model", "Model", kind="text", group=""),
        Column("llm", "LLM", kind="check", group=""),
        Column("lora", "LoRA", kind="check", group=""),
        Column("lane", "Lane", kind="check", group=""),
        Column("params", "Trainable params", kind="params", group=""),
        Column("seeds", "Seeds", kind="int", group=""),
        Column("converged", "Converged", kind="text", group=""),
        *tables.metric_columns(k),
        *(tables.av2_metric_columns(k) if av2 else []),
        *tables.mean_interval_columns(k),
        *_offroad_columns(rows),
        # no full model: no differences; the sample-level column beside scene-level ones
        *(tables.delta_columns(k, sample_level=scene_level) if full_runs else []),
        *_published_columns(k),
        Column("paper_params", "paper params", "Params", kind="params", group="published"),
    ]
    number = {5: "V", 10: "VI"}.get(k)
    title = f"Ablation of Traj-LLM, K={k}" + (f" (the paper's Table {number})" if number else "")
    split = next((r.report_split for r in runs if r.report_split), "the reported split")
    notes = [
        tables.MR_NOTE,
        *([tables.AV2_NOTE] if av2 else []),
        "Measured: mean ± sample std over seeds (no spread with one seed). "
        "LLM / LoRA / Lane: the components each variant keeps in this code.",
        f"minADE [95% CI]: the row's mean over seeds and samples with its 95 % bootstrap "
        f"interval ({scope}).",
        (
            f"Δ vs Traj-LLM: the row's mean minus the full model's on the same samples, with the "
            f"95 % paired-bootstrap interval ({scope}; the same draws for both rows); a "
            "baseline's single deterministic row is paired with every seed. '-': no per-sample "
            "metrics to resample."
            + (
                f" Δ minADE_{k} [95% CI, samples only]: the same difference with the samples "
                "resampled as if independent (no scene level), for comparison: narrower, and "
                "not a statement about new scenes."
                if scene_level
                else ""
            )
            if full_runs
            else "No Δ columns: the full model is not among the variants."
        ),
        tables.CONVERGED_NOTE,
        "Published columns: the paper's numbers on the full nuScenes val split, for reference; "
        "not comparable to measurements on other data. The paper prints no Lane mark for "
        "w/o LoRA, though its text keeps the lane module in that variant.",
        "An oracle sees the future and is shown for scale only.",
        *extra_notes,
    ]
    floor = tables.offroad_floor([*full_runs, *runs, *[b for b in baselines if b.k == k]])
    return study_table(
        f"ablation_k{k}",
        title,
        columns,
        rows,
        provenance,
        notes,
        tables.offroad_note(floor, str(split)),
        [] if published else [f"The paper publishes no ablation for K={k}."],
    )


def _check_ablation(config: AblationConfig) -> tuple[str, ...]:
    """Variants, learned baselines and baselines checked; returns the baselines' names."""
    unknown = sorted(set(config.variants) - set(VARIANTS))
    if unknown or not config.variants:
        raise ConfigError(f"variants must be among {VARIANTS}, got {list(config.variants)}")
    unknown = sorted(
        m for m in set(config.learned_baselines) - set(LEARNED_BASELINES) if not is_plugin(m)
    )
    if unknown:
        raise ConfigError(f"unknown learned baselines {unknown}; known: {LEARNED_BASELINES}")
    baseline_names = default_baselines() if config.baselines is None else tuple(config.baselines)
    _check_baselines(baseline_names)
    return baseline_names


def _ablation_specs(config: AblationConfig, settings: SweepSettings) -> list[RunSpec]:
    specs = [
        RunSpec("trajllm", v, k, 1.0, s)
        for v in VARIANTS
        if v in config.variants
        for k in settings.ks
        for s in settings.seeds
    ]
    return specs + [
        RunSpec(m, "full", k, 1.0, s)
        for m in config.learned_baselines
        for k in settings.ks
        for s in settings.seeds
    ]


def run_ablation(
    config: AblationConfig, runner: Runner | None = None, console: Console | None = None
) -> SweepOutcome:
    """Train/evaluate every variant x K x seed (+ learned baselines), evaluate the other
    baselines on the same val split, and write Tables V/VI for each K. With
    ``config.folds.count``: the same in every scene fold
    (:mod:`~trajbench.harness.sweep.folds`), the tables pooled over the folds."""
    console = console or Console()
    boot = BootstrapSettings(check_resamples(config.bootstrap), int(config.bootstrap_seed))
    if config.folds.count is not None:
        return _run_ablation_folds(config, boot, runner, console)
    settings, train_split, val_split = _prepare(config.settings)
    baseline_names = _check_ablation(config)
    runs = execute_runs(_ablation_specs(config, settings), settings, runner, console)
    baselines = evaluate_baselines(baseline_names, settings, console, split=val_split)
    provenance = make_provenance(settings, train_split, val_split, runs=runs)
    return _write_ablation(config, settings, runs, runs, baselines, provenance, boot, ())


def _run_ablation_folds(
    config: AblationConfig, boot: BootstrapSettings, runner: Runner | None, console: Console
) -> SweepOutcome:
    """Every fold's ablation, then Tables V/VI over the pooled folds."""
    plan, fold_settings = folds.prepare_folds(config.settings, config.folds)
    baseline_names = _check_ablation(config)
    source, train_split, val_split = _prepare(config.settings)
    prepared = [_prepare(s)[0] for s in fold_settings]  # every fold checked before any run
    for fold in plan.folds:
        console.print(fold.describe(), markup=False, highlight=False)
    groups = [(_ablation_specs(config, settings), settings) for settings in prepared]
    runs_by_fold = [
        folds.tag_runs(runs, fold)
        for runs, fold in zip(execute_groups(groups, runner, console), plan.folds, strict=True)
    ]
    baselines_by_fold = [
        evaluate_baselines(baseline_names, settings, console, split=str(settings.val_split))
        for settings in prepared
    ]
    out = Path(config.settings.out)
    pooled = folds.pool_runs(runs_by_fold, out, plan)
    every_run = [r for runs in runs_by_fold for r in runs]
    provenance = make_provenance(source, train_split, val_split, plan.provenance(), runs=every_run)
    pooled_baselines = folds.pool_baselines(baselines_by_fold, out, plan)
    return _write_ablation(
        config, prepared[0], pooled, every_run, pooled_baselines, provenance, boot, plan.notes()
    )


def _write_ablation(
    config: AblationConfig,
    settings: SweepSettings,
    runs: Sequence[RunResult],
    recorded: Sequence[RunResult],
    baselines: Sequence[BaselineResult],
    provenance: prov.Provenance,
    boot: BootstrapSettings,
    notes: Sequence[str],
) -> SweepOutcome:
    """Tables V/VI of ``runs`` under ``config.settings.out`` and the runs file of
    ``recorded`` (the same runs, or every fold's)."""
    outcome = SweepOutcome(runs=list(recorded))
    tables_dir = Path(config.settings.out) / "tables"
    for k in settings.ks:
        parameters: dict[str, int | None] = {}
        for variant in config.variants:
            found = [
                r.trainable_parameters
                for r in runs
                if r.spec.model == "trajllm" and r.spec.variant == variant and r.spec.k == k
            ]
            parameters[variant] = (
                found[0]
                if found and found[0] is not None
                else trainable_parameters(RunSpec("trajllm", variant, k, 1.0, 0), settings)
            )
        table = ablation_table(
            k,
            runs,
            baselines,
            parameters,
            provenance,
            variants=config.variants,
            bootstrap=boot,
            extra_notes=notes,
        )
        outcome.tables[table.name] = report.write_table(table, tables_dir, columns=settings.columns)
    outcome.runs_file = Path(config.settings.out) / "ablation_runs.json"
    write_runs(outcome.runs_file, recorded, baselines)
    return outcome
