"""The published checkpoints reproduce the committed scene-fold table without training.

From the committed files alone: the real nuScenes-mini scenes are converted with the
results README's command, fold 0's shards are written as ``ablate --folds 4`` writes
them (``leaderboards/checkpoints/fold_shards.py``), and ``trajbench evaluate`` of the
published fold-0 Traj-LLM checkpoint must give the committed fold-0 row of
``ablation_runs.json`` to the printed digits. The real data are ``../shared/data``
(skipped locally when missing, a failure in CI: ``conftest.shared_data``).
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
from typer.testing import CliRunner

from trajbench.cli import _app

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ROOT = Path(__file__).resolve().parents[1]
PUBLISHED = ROOT / "leaderboards" / "checkpoints"
COMMITTED = ROOT / "leaderboards/results/real-nuscenes-mini-scenarionet/scene-folds"
# the results README's conversion of the eight mini_train scenes
CONVERT = ["--split-mode", "seeded", "--val-fraction", "0.25", "--split-seed", "0"]
CONVERT += ["--select-fraction", "0.125"]
PRINTED = {  # metric -> decimals the committed tables print
    **{f"{m}_{k}": 3 for m in ("minADE", "minFDE", "MR_nuscenes", "MR_endpoint") for k in (1, 5)},
    "offroad_rate": 3,
}


def _script(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, PUBLISHED / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _committed_row(fold: int, model: str) -> dict[str, Any]:
    rows = json.loads((COMMITTED / "ablation_runs.json").read_text())
    (row,) = [
        r for r in rows if r.get("fold") == fold and r["model"] == model and r["variant"] == "full"
    ]
    return dict(row)


def test_every_fold_publishes_both_models_with_what_evaluate_reads() -> None:
    for fold in range(4):
        for name, model in (("trajllm-full", "trajllm"), ("lstm_cv-full", "lstm_cv")):
            folder = PUBLISHED / f"fold-{fold}" / name
            record = json.loads((folder / "config.json").read_text())
            assert record["run"]["model"] == model and (folder / "checkpoints/best.pt").is_file()
            published = json.loads((folder / "published.json").read_text())
            committed = _committed_row(fold, model)["run_dir"]  # relative to the sweep's root
            assert published["source_run"].endswith(committed.split("scene-folds/")[-1])
    size = sum(p.stat().st_size for p in PUBLISHED.rglob("*") if p.is_file())
    assert size < 6_000_000, f"{size} bytes published"


def test_fold0_traj_llm_checkpoint_reproduces_the_committed_row(
    shared_data: Any, tmp_path: Path
) -> None:
    real = shared_data("scenarionet-nuscenes-mini")
    runner = CliRunner()
    shards = tmp_path / "real-mini"
    done = runner.invoke(
        _app, ["convert", "--source", "scenarionet", str(real), "--out", str(shards), *CONVERT]
    )
    assert done.exit_code == 0, done.output
    folds = _script("fold_shards").write_folds(shards, tmp_path / "published", 4, 0)
    out = tmp_path / "eval"
    done = runner.invoke(
        _app,
        [
            "evaluate",
            "--run",
            str(PUBLISHED / "fold-0" / "trajllm-full"),
            "--shards",
            str(folds[0]),
            "--split",
            "val",
            "--out",
            str(out),
        ],  # fmt: skip
    )
    assert done.exit_code == 0, done.output
    result = json.loads((out / "metrics_val_best.json").read_text())
    row = _committed_row(0, "trajllm")
    assert result["num_samples"] == 206 and result["provenance"]["checkpoint_step"] == 720
    ours = {**result["metrics"], "offroad_rate": result["offroad_rate"]}
    for key, digits in PRINTED.items():
        assert f"{ours[key]:.{digits}f}" == f"{row[key]:.{digits}f}", key
    # evaluate wrote into --out only: the published folder stays as committed
    assert sorted(p.name for p in (PUBLISHED / "fold-0" / "trajllm-full").iterdir()) == [
        "DONE",
        "checkpoints",
        "config.json",
        "env.json",
        "published.json",
    ]
    shutil.rmtree(out)
