"""Interim scene-fold table: the learned LSTMs and the non-learned baselines pooled over
the 4 scene folds, with scene-level intervals, written while the Traj-LLM fold runs of
the same sweep still train (``trajbench ablate --folds 4`` writes the full table once
they are done). Reuses the sweep's finished runs and never trains; run from the
repository root after the sweep's LSTM runs have finished:

    python leaderboards/results/real-nuscenes-mini-scenarionet/scene-folds/interim.py \
        --shards data/real-mini --sweep results/scene-folds

Writes, next to this file, ``tables/ablation_k5_interim.{md,csv,json,tex}``,
``ablation_runs_interim.{json,csv}`` (every fold's run, with its fold and scenes) and
``deltas_vs_lstm_cv.json`` (each row minus the anchored LSTM, scene- and sample-level).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rich.console import Console

from trajbench import report
from trajbench.core.errors import TrajbenchError
from trajbench.harness.options import TrainingOptions
from trajbench.harness.sweep import (
    SweepSettings,
    ablation_table,
    default_baselines,
    evaluate_baselines,
    folds,
    make_provenance,
    write_runs,
)
from trajbench.harness.sweep.runs import execute_groups
from trajbench.harness.sweep.settings import RunSpec
from trajbench.harness.sweep.study import BootstrapSettings, _prepare
from trajbench.report import tables

HERE = Path(__file__).resolve().parent
LEARNED = ("lstm", "lstm_cv")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--shards", type=Path, required=True)
    parser.add_argument("--sweep", type=Path, required=True)
    args = parser.parse_args()
    training = TrainingOptions(
        preset="tiny", batch_size=16, lr=0.002, max_lanes=64, max_agents=16, threads=1
    )
    settings = SweepSettings(
        shards=args.shards.resolve(),
        out=args.sweep.resolve(),
        training=training,
        ks=(5,),
        seeds=(0,),
        progress=False,
    )
    plan, fold_settings = folds.prepare_folds(settings, folds.FoldSettings(4, 0))
    prepared = [_prepare(s)[0] for s in fold_settings]
    specs = [RunSpec(m, "full", 5, 1.0, 0) for m in LEARNED]
    for fold_setting in prepared:
        for spec in specs:
            if not (fold_setting.runs_dir() / spec.name / "DONE").is_file():
                raise TrajbenchError(f"{fold_setting.runs_dir() / spec.name}: not finished")
    console = Console(stderr=True)
    groups = [(specs, s) for s in prepared]
    runs_by_fold = [
        folds.tag_runs(runs, fold)
        for runs, fold in zip(execute_groups(groups, None, console), plan.folds, strict=True)
    ]
    baselines_by_fold = [
        evaluate_baselines(default_baselines(), s, console, split="val") for s in prepared
    ]
    pooled = folds.pool_runs(runs_by_fold, settings.out, plan)
    pooled_baselines = folds.pool_baselines(baselines_by_fold, settings.out, plan)
    source, train_split, val_split = _prepare(settings)
    every_run = [r for runs in runs_by_fold for r in runs]
    extra = {
        **plan.provenance(),
        "interim": "learned LSTMs and baselines only; the Traj-LLM fold runs were not finished",
    }
    provenance = make_provenance(source, train_split, val_split, extra, runs=every_run)
    boot = BootstrapSettings(1000, 0)
    table = ablation_table(
        5,
        pooled,
        pooled_baselines,
        {},
        provenance,
        variants=(),
        bootstrap=boot,
        extra_notes=plan.notes(),
    )
    table.name = "ablation_k5_interim"
    table.title = "Interim, K=5: the learned LSTMs and the baselines over 4 scene folds"
    report.write_table(table, HERE / "tables")
    write_runs(HERE / "ablation_runs_interim.json", every_run, pooled_baselines)
    anchored = [r for r in pooled if r.spec.model == "lstm_cv"]
    rows: dict[str, list[Any]] = {r.spec.model: [r] for r in pooled if r.spec.model != "lstm_cv"}
    rows.update({b.name: [b] for b in pooled_baselines})
    deltas: dict[str, dict[str, Any]] = {}
    for name, chosen in rows.items():
        deltas[name] = {}
        for key in ("minADE_1", "minADE_5", "minFDE_5"):
            for level in ("scenes", "samples"):
                interval = tables.delta_interval(
                    chosen, anchored, key, boot.resamples, boot.seed, level=level
                )
                deltas[name][f"{key} [{level}]"] = interval and interval.to_dict()
    (HERE / "deltas_vs_lstm_cv.json").write_text(json.dumps(deltas, indent=1) + "\n")


if __name__ == "__main__":
    main()
