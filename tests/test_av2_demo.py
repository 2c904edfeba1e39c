"""`trajbench demo --source av2` end to end with the real trainer, as small as it gets:
synthetic AV2-layout data -> the AV2 converter -> ablation and few-shot at K = 6."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from trajbench.cli import app
from trajbench.harness import sweep


@pytest.mark.slow
def test_av2_demo_runs_end_to_end(tmp_path: Path) -> None:
    training = dataclasses.replace(
        sweep.demo_training("av2"), steps=1, batch_size=4, max_agents=4, max_lanes=16, threads=1
    )
    config = sweep.DemoConfig(
        out=tmp_path, source="av2", scenes=8, ks=(6,), ratios=(0.5,), training=training,
        jobs=1, plots=1, progress=False,
    )  # fmt: skip
    outcome = sweep.run_demo(config)

    manifest = json.loads((outcome.shards / "manifest.json").read_text())
    assert manifest["source"] == "av2" and manifest["data_source"] == "synthetic AV2-layout dataset"
    assert manifest["time_grid"] == {"step_s": 0.1, "history_steps": 50, "future_steps": 60}
    # one focal sample per scenario: 8 train, 8 // 3 val
    assert {s: e["samples"] for s, e in manifest["splits"].items()} == {"train": 8, "val": 2}
    assert sorted(outcome.ablation.tables) == ["ablation_k6"]
    assert sorted(outcome.fewshot.tables) == ["fewshot_k6"]
    rows = json.loads(outcome.ablation.tables["ablation_k6"]["json"].read_text())["rows"]
    assert any(r["model"].startswith("constant velocity") for r in rows)
    # AV2's metrics beside nuScenes', each under its convention, for runs and baselines
    table = outcome.ablation.tables["ablation_k6"]["md"].read_text()
    assert "minADE_6 (AV2)" in table and "MR_6 (AV2)" in table and "ADE of the mode with" in table
    assert all(isinstance(r.get("av2_minADE_6"), (int, float, dict)) for r in rows), rows[0]
    # every trained run predicted K = 6 modes of 60 steps (x, y) for each val sample
    run_dirs = {r.run_dir for r in outcome.ablation.runs + outcome.fewshot.runs if r.run_dir}
    assert len(run_dirs) == 4 + 1 + 1  # 4 variants + LSTM, one few-shot ratio (100 % reused)
    for run_dir in run_dirs:
        predictions = pq.read_table(Path(run_dir) / "predictions_val.parquet").to_pydict()
        assert len(predictions["sample_id"]) == 2 * 6
        assert sorted(set(predictions["mode"])) == list(range(6))
        assert {len(t) for t in predictions["trajectory"]} == {60 * 2}
    assert outcome.figures and "trajbench demo --source av2" in outcome.summary.read_text()


def test_demo_refuses_an_unknown_source(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo"
    monkeypatch.setattr(sys, "argv", ["trajbench", "demo", "--source", "waymo", "--out", str(out)])
    with pytest.raises(SystemExit) as done:
        app()
    assert done.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--source must be one of" in err, err
    assert not out.exists()
