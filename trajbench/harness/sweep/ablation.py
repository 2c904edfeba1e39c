"""The ablation study: every variant x K x seed (+ the learned baselines) trained and
evaluated, the other baselines on the same split, and Tables V / VI."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console

from trajbench import report
from trajbench.core.errors import ConfigError
from trajbench.eval import provenance as prov
from trajbench.eval.bootstrap import check_resamples
from trajbench.harness.sweep.baseline_eval import (
    BaselineResult,
    _check_baselines,
    default_baselines,
    evaluate_baselines,
)
from trajbench.harness.sweep.describe import make_provenance, trainable_parameters
from trajbench.harness.sweep.runs import Runner, execute_runs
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


def ablation_table(
    k: int,
    runs: Sequence[RunResult],
    baselines: Sequence[BaselineResult],
    parameters: Mapping[str, int | None],
    provenance: prov.Provenance,
    variants: Sequence[str] = VARIANTS,
    bootstrap: BootstrapSettings | None = None,
) -> Table:
    """Table V (K=5) / VI (K=10): variants, the learned baselines, then the others.

    Measured columns: minADE / minFDE / MR_k (nuScenes) / MR_k (endpoint) at k = 1 and
    K (mean ± std over seeds), the convergence flag, and for every row but Traj-LLM
    ``Δ vs Traj-LLM [95% CI]`` of minADE_K and minFDE_K: the paired two-level bootstrap
    of :func:`trajbench.eval.bootstrap.paired_bootstrap` (seeds paired by value, samples by
    id; a baseline's one deterministic row is broadcast over the seeds), marked with a
    dagger where the interval excludes zero. Off-road (with its ground-truth floor in
    the notes) when the data has maps. Then the paper's published numbers."""
    boot = bootstrap or BootstrapSettings()
    published = report.published_ablation(k)
    published_params = report.published_parameters()
    full_runs = [
        r for r in runs if r.spec.model == "trajllm" and r.spec.variant == "full" and r.spec.k == k
    ]

    def deltas(chosen: Sequence[Any]) -> dict[str, Any]:
        if not full_runs or chosen is full_runs:
            return {}
        return {
            f"delta_{m}_{k}": tables.delta_interval(
                chosen, full_runs, f"{m}_{k}", boot.resamples, boot.seed
            )
            for m in ("minADE", "minFDE")
        }

    keys = [*tables.metric_keys(k), "offroad_rate"]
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
            "model": LEARNED_BASELINE_LABELS[model],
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
    columns = [
        Column("model", "Model", kind="text", group=""),
        Column("llm", "LLM", kind="check", group=""),
        Column("lora", "LoRA", kind="check", group=""),
        Column("lane", "Lane", kind="check", group=""),
        Column("params", "Trainable params", kind="params", group=""),
        Column("seeds", "Seeds", kind="int", group=""),
        Column("converged", "Converged", kind="text", group=""),
        *tables.metric_columns(k),
        *_offroad_columns(rows),
        *(tables.delta_columns(k) if full_runs else []),  # no full model: no differences
        *_published_columns(k),
        Column("paper_params", "paper params", "Params", kind="params", group="published"),
    ]
    number = {5: "V", 10: "VI"}.get(k)
    title = f"Ablation of Traj-LLM, K={k}" + (f" (the paper's Table {number})" if number else "")
    split = next((r.report_split for r in runs if r.report_split), "the reported split")
    notes = [
        tables.MR_NOTE,
        "Measured: mean ± sample std over seeds (no spread with one seed). "
        "LLM / LoRA / Lane: the components each variant keeps in this code.",
        (
            f"Δ vs Traj-LLM: the row's mean minus the full model's on the same samples, with the "
            f"95 % paired-bootstrap interval ({boot.resamples} resamples of seeds and samples, "
            f"generator seed {boot.seed}); a baseline's single deterministic row is paired with "
            "every seed. '-': no per-sample metrics to resample."
            if full_runs
            else "No Δ columns: the full model is not among the variants."
        ),
        tables.CONVERGED_NOTE,
        "Published columns: the paper's numbers on the full nuScenes val split, for reference; "
        "not comparable to measurements on other data. The paper prints no Lane mark for "
        "w/o LoRA, though its text keeps the lane module in that variant.",
        "An oracle sees the future and is shown for scale only.",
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


def run_ablation(
    config: AblationConfig, runner: Runner | None = None, console: Console | None = None
) -> SweepOutcome:
    """Train/evaluate every variant x K x seed (+ learned baselines), evaluate the other
    baselines on the same val split, and write Tables V/VI for each K."""
    console = console or Console()
    boot = BootstrapSettings(check_resamples(config.bootstrap), int(config.bootstrap_seed))
    settings, train_split, val_split = _prepare(config.settings)
    unknown = sorted(set(config.variants) - set(VARIANTS))
    if unknown or not config.variants:
        raise ConfigError(f"variants must be among {VARIANTS}, got {list(config.variants)}")
    learned = tuple(config.learned_baselines)
    unknown = sorted(set(learned) - set(LEARNED_BASELINES))
    if unknown:
        raise ConfigError(f"unknown learned baselines {unknown}; known: {LEARNED_BASELINES}")
    baseline_names = default_baselines() if config.baselines is None else tuple(config.baselines)
    _check_baselines(baseline_names)
    specs = [
        RunSpec("trajllm", v, k, 1.0, s)
        for v in VARIANTS
        if v in config.variants
        for k in settings.ks
        for s in settings.seeds
    ]
    specs += [
        RunSpec(m, "full", k, 1.0, s) for m in learned for k in settings.ks for s in settings.seeds
    ]
    runs = execute_runs(specs, settings, runner, console)
    baselines = evaluate_baselines(baseline_names, settings, console, split=val_split)
    provenance = make_provenance(settings, train_split, val_split, runs=runs)
    outcome = SweepOutcome(runs=runs)
    tables_dir = Path(settings.out) / "tables"
    for k in settings.ks:
        parameters: dict[str, int | None] = {}
        for variant in config.variants:
            recorded = [
                r.trainable_parameters
                for r in runs
                if r.spec.model == "trajllm" and r.spec.variant == variant and r.spec.k == k
            ]
            parameters[variant] = (
                recorded[0]
                if recorded and recorded[0] is not None
                else trainable_parameters(RunSpec("trajllm", variant, k, 1.0, 0), settings)
            )
        table = ablation_table(
            k, runs, baselines, parameters, provenance, variants=config.variants, bootstrap=boot
        )
        outcome.tables[table.name] = report.write_table(table, tables_dir)
    outcome.runs_file = Path(settings.out) / "ablation_runs.json"
    write_runs(outcome.runs_file, runs, baselines)
    return outcome
