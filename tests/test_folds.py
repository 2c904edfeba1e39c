"""Scene-fold cross-validation (``ablate`` / ``fewshot --folds N``) with a fast stand-in
runner: every scene reported exactly once, never by a fold that trained or selected on
it, pooled tables whose intervals resample the scenes, resumption, and bad input."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from shard_fixtures import SOURCE, make_sample

from trajbench import schema
from trajbench.core.errors import ConfigError
from trajbench.harness import sweep
from trajbench.harness.options import TrainingOptions
from trajbench.harness.sweep.folds import FoldSettings, plan_folds

SCENE_SIZE = 8
VARIANT_SCORE = {"full": 1.0, "no_llm": 1.5}


def write_scene_shards(root: Path, splits: dict[str, int]) -> Path:
    """A shard folder whose scenes are ``<split>-scene-<j>`` of SCENE_SIZE samples each."""
    lane_segment_points = 10
    for split, count in splits.items():
        rows = []
        for i in range(count):
            row = make_sample(split, i, 0, lane_segment_points)
            row["scene_name"] = f"{split}-scene-{i // SCENE_SIZE}"
            rows.append(row)
        schema.write_shard(rows, root / split / "shard-00000.parquet", lane_segment_points)
    manifest = {
        "schema_version": schema.SCHEMA_VERSION,
        "source": SOURCE,
        "lane_segment_points": lane_segment_points,
        "splits": splits,
        "fingerprint": "fixture-scenes",
    }
    schema.atomic_write_json(root / "manifest.json", manifest)
    return root


def _scenes(shards: str, split: str) -> list[str]:
    from trajbench.data import ShardDataset

    return sorted({str(s["scene_name"]) for s in ShardDataset(shards, split).samples})


def _scene_value(scene: str) -> float:
    """A per-scene error level: scenes differ, samples of one scene do not much."""
    return 1.0 + (sum(map(ord, scene)) % 7) * 0.25


class SceneRunner:
    """Records the scenes each run trains and selects on; evaluates to per-sample errors
    that depend on the scene and the variant, with each sample's scene_name."""

    calls: list[str] = []

    def train(self, spec: sweep.RunSpec, settings: sweep.SweepSettings, run_dir: Path) -> Path:
        SceneRunner.calls.append(spec.name)
        run_dir.mkdir(parents=True, exist_ok=True)
        select = settings.training.select_split
        record = {
            "run": {"shards": str(settings.shards), "seed": spec.seed},
            "train_scenes": _scenes(str(settings.shards), str(settings.train_split)),
            "select_scenes": [] if select == "none" else _scenes(str(settings.shards), str(select)),
            "converged": True,
            "model": {"trainable_parameters": 1000},
        }
        schema.atomic_write_json(run_dir / "config.json", record)
        (run_dir / "DONE").write_text("{}")
        return run_dir

    def evaluate(
        self, run_dir: Path, split: str, checkpoint: str = "best", out_dir: Path | None = None
    ) -> dict[str, Any]:
        from trajbench.data import ShardDataset
        from trajbench.eval.evaluation import write_parquet

        config = json.loads((run_dir / "config.json").read_text())
        samples = ShardDataset(config["run"]["shards"], split).samples
        variant = run_dir.name.split("-")[1]
        scale = VARIANT_SCORE.get(variant, 2.0)
        scenes = [str(s["scene_name"]) for s in samples]
        jitter = 0.01 * (np.arange(len(samples)) % 3)
        columns: dict[str, Any] = {
            "location": ["fixture-town"] * len(samples),
            "scene_name": scenes,
        }
        for k in (1, 5):
            value = scale * np.array([_scene_value(s) for s in scenes]) * (2.0 if k == 1 else 1.0)
            value = value + jitter
            columns.update(
                {
                    f"minADE_{k}": value,
                    f"minFDE_{k}": 2 * value,
                    f"MR_endpoint_{k}": np.minimum(1.0, value / 8),
                    f"MR_nuscenes_{k}": np.minimum(1.0, value / 6),
                    f"brier_minFDE_{k}": 2 * value + 0.5,
                }
            )
        frame = pd.DataFrame(
            columns, index=pd.Index([s["sample_id"] for s in samples], name="sample_id")
        )
        write_parquet(frame, run_dir / f"per_sample_{split}.parquet")
        metrics = {
            key: float(frame[key].mean())
            for key in columns
            if key not in ("location", "scene_name")
        }
        result = {"split": split, "metrics": metrics}
        schema.atomic_write_json(run_dir / f"metrics_{split}.json", result)
        return result


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # 6 scenes of 8 samples: 3 in train, 1 in train_val, 2 in val
    root = tmp_path_factory.mktemp("scenes") / "shards"
    return write_scene_shards(root, {"train": 24, "train_val": 8, "val": 16})


ALL_SCENES = sorted(
    [f"train-scene-{j}" for j in range(3)]
    + ["train_val-scene-0"]
    + [f"val-scene-{j}" for j in range(2)]
)


def _settings(shards: Path, out: Path, **training: Any) -> sweep.SweepSettings:
    return sweep.SweepSettings(
        shards=shards,
        out=out,
        ks=(5,),
        seeds=(0,),
        progress=False,
        training=TrainingOptions(batch_size=4, **training),
    )


def _ablation(
    shards: Path, out: Path, folds: int | None = 3, **training: Any
) -> sweep.AblationConfig:
    return sweep.AblationConfig(
        settings=_settings(shards, out, **training),
        variants=("full", "no_llm"),
        baselines=(),
        learned_baselines=(),
        bootstrap=200,
        folds=FoldSettings(folds, 0),
    )


def test_every_scene_is_reported_once_by_a_fold_that_never_saw_it(
    shards: Path, tmp_path: Path
) -> None:
    SceneRunner.calls = []
    outcome = sweep.run_ablation(_ablation(shards, tmp_path), runner=SceneRunner())
    assert len(SceneRunner.calls) == 3 * 2  # 3 folds x 2 variants
    # every fold's run trained and selected only on scenes it does not report
    by_fold: dict[int, list[str]] = {}
    for run in outcome.runs:
        assert run.fold is not None and run.fold_scenes
        config = json.loads((Path(run.run_dir) / "config.json").read_text())
        reported = _scenes(config["run"]["shards"], "val")
        assert len(reported) == 2 and len(config["select_scenes"]) == 1
        assert not set(reported) & set(config["train_scenes"])
        assert not set(reported) & set(config["select_scenes"])
        assert not set(config["select_scenes"]) & set(config["train_scenes"])
        assert len(config["train_scenes"]) == 3
        by_fold.setdefault(run.fold, reported)
    assert sorted(s for scenes in by_fold.values() for s in scenes) == ALL_SCENES
    # the pooled per-sample errors: every sample of every scene exactly once
    pooled = list((tmp_path / "pooled" / "runs").glob("trajllm-full-*/per_sample_val.parquet"))
    assert len(pooled) == 1
    frame = pd.read_parquet(pooled[0])
    assert len(frame) == 48 and not frame.index.has_duplicates
    assert sorted(frame["scene_name"].unique()) == ALL_SCENES
    assert (frame.groupby("scene_name").size() == SCENE_SIZE).all()
    assert sorted(frame["fold"].unique()) == [0, 1, 2]
    # the table's numbers are the means over the 48 pooled samples, its intervals
    # resample the 6 scenes
    table = json.loads(outcome.tables["ablation_k5"]["json"].read_text())
    full = next(r for r in table["rows"] if r["model"] == "Traj-LLM")
    assert full["minADE_5"]["mean"] == pytest.approx(frame["minADE_5"].mean())
    no_llm = next(r for r in table["rows"] if r["model"] != "Traj-LLM")
    assert no_llm["delta_minADE_5"]["scenes"] == 6
    assert no_llm["delta_minADE_5_samples"]["scenes"] is None
    assert full["ci_minADE_1"]["scenes"] == 6
    # the difference is 0.5 x the scene level: the scene interval is wider than the
    # sample one (the spread is between scenes)
    scene_width = no_llm["delta_minADE_5"]["high"] - no_llm["delta_minADE_5"]["low"]
    sample_width = (
        no_llm["delta_minADE_5_samples"]["high"] - no_llm["delta_minADE_5_samples"]["low"]
    )
    assert scene_width > 1.5 * sample_width
    text = outcome.tables["ablation_k5"]["md"].read_text()
    assert "resamples of the 6 scenes" in text
    provenance = outcome.tables["ablation_k5"]["provenance"].read_text()
    assert "3 folds of the 6 scenes" in provenance and "fold 2: reports" in provenance
    # fold membership in the runs CSV
    with (tmp_path / "ablation_runs.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    trained = [r for r in rows if r["fold"]]
    assert sorted({r["fold"] for r in trained}) == ["0", "1", "2"]
    assert all(r["fold_scenes"].startswith("report ") for r in trained)
    # resumable: a second sweep trains nothing and gives the same table
    SceneRunner.calls = []
    again = sweep.run_ablation(_ablation(shards, tmp_path), runner=SceneRunner())
    assert SceneRunner.calls == []
    second = json.loads(again.tables["ablation_k5"]["json"].read_text())
    assert second["rows"] == table["rows"]


def test_fewshot_folds_pool_every_ratio(shards: Path, tmp_path: Path) -> None:
    config = sweep.FewshotConfig(
        settings=_settings(shards, tmp_path),
        ratios=(0.5,),
        bootstrap=200,
        reference_baseline=None,
        folds=FoldSettings(3, 0),
    )
    SceneRunner.calls = []
    outcome = sweep.run_fewshot(config, runner=SceneRunner())
    assert len(SceneRunner.calls) == 3 * 2  # 50 % and 100 %, 3 folds
    table = json.loads(outcome.tables["fewshot_k5"]["json"].read_text())
    half = table["rows"][0]
    assert half["ci_minADE_5"]["scenes"] == 6 and half["ci_minADE_5"]["samples"] == 48
    assert "(per fold)" in half["train_samples"]


def test_fold_plan_is_a_seeded_partition(shards: Path, tmp_path: Path) -> None:
    settings = _settings(shards, tmp_path)
    plan = plan_folds(settings, FoldSettings(3, 7))
    assert plan_folds(settings, FoldSettings(3, 7)) == plan
    reported = [s for fold in plan.folds for s in fold.report]
    assert sorted(reported) == ALL_SCENES
    selecting = [fold.select for fold in plan.folds]
    assert sorted(s for s in selecting if s) == sorted(set(selecting))  # each selects once
    others = {plan_folds(settings, FoldSettings(3, seed)).folds[0].report for seed in range(6)}
    assert len(others) > 1  # the seed moves the scenes


def test_no_selection_trains_on_every_other_scene(shards: Path, tmp_path: Path) -> None:
    plan = plan_folds(_settings(shards, tmp_path, select_split="none"), FoldSettings(6, 0))
    assert all(f.select is None and len(f.train) == 5 for f in plan.folds)


def test_bad_folds_fail_before_any_training(shards: Path, tmp_path: Path) -> None:
    SceneRunner.calls = []
    with pytest.raises(ConfigError, match="only 6 scenes"):
        sweep.run_ablation(_ablation(shards, tmp_path, folds=7), runner=SceneRunner())
    with pytest.raises(ConfigError, match=">= 2"):
        sweep.run_ablation(_ablation(shards, tmp_path, folds=1), runner=SceneRunner())
    two = write_scene_shards(tmp_path / "two", {"train": 8, "val": 8})
    with pytest.raises(ConfigError, match="none left for selection"):
        sweep.run_ablation(_ablation(two, tmp_path / "o2", folds=2), runner=SceneRunner())
    assert SceneRunner.calls == []
    assert not (tmp_path / "folds").exists()


@pytest.mark.parametrize(
    ("splits", "folds", "message"),
    [
        ({"train": 24, "val": 24}, "9", "--folds 9: "),  # 6 scenes
        ({"train": 8, "val": 8}, "2", "none left for selection"),  # 2 scenes
    ],
)
@pytest.mark.parametrize("command", ["ablate", "fewshot"])
def test_cli_bad_folds_exit_2_with_one_line(
    command: str,
    splits: dict[str, int],
    folds: str,
    message: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from trajbench import cli

    root = write_scene_shards(tmp_path / "shards", splits)
    out = tmp_path / "o"
    argv = ["trajbench", command, "--shards", str(root), "--out", str(out), "--k", "5"]
    monkeypatch.setattr(sys, "argv", [*argv, "--folds", folds])
    with pytest.raises(SystemExit) as exit_info:
        cli.app()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (out / "folds").exists()
