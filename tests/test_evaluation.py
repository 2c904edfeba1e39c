"""trajbench.eval.evaluation: one loop for models and baselines, per-sample metrics that
average to the dataset metrics, caps, the off-road floor, and shard checks."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import torch
from shapely import wkb
from shapely.geometry import box
from shard_fixtures import LOCATION, write_shard_folder
from torch import nn

from trajbench.core.errors import DataError
from trajbench.data import Batch, ShardDataset
from trajbench.eval import evaluation
from trajbench.eval.metrics import compute_metrics
from trajbench.harness import experiment
from trajbench.interface import Prediction
from trajbench.schema import atomic_write_bytes, atomic_write_json

# Mode j is the ground truth shifted sideways by OFFSETS[j] metres (a constant error);
# PROBS ranks them 2.5 m, 1.5 m, 0.5 m, 3.0 m, 4.0 m.
OFFSETS = (0.5, 1.5, 2.5, 3.0, 4.0)
PROBS = (0.2, 0.25, 0.3, 0.15, 0.1)


class Shifted:
    """A 'predictor' with known errors; records the batch shapes it was given."""

    name = "shifted truth"

    def __init__(self) -> None:
        self.shapes: list[tuple[int, int]] = []

    def predict(self, batch: Batch, num_modes: int) -> Prediction:
        self.shapes.append((int(batch.agent_history.shape[1]), int(batch.lane_points.shape[1])))
        offsets = torch.tensor(OFFSETS[:num_modes], dtype=torch.float32)
        trajectories = batch.future[:, None].repeat(1, num_modes, 1, 1).clone()
        trajectories[..., 0] += offsets[None, :, None]
        probabilities = torch.tensor(PROBS[:num_modes]).expand(batch.size, num_modes)
        return Prediction(trajectories, probabilities / probabilities.sum(-1, keepdim=True))


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_shard_folder(tmp_path_factory.mktemp("eval") / "shards", {"mini_val": 9})


def test_per_sample_means_are_the_dataset_metrics(shards: Path) -> None:
    result = evaluation.evaluate_predictor(
        Shifted(), shards, "mini_val", 5, max_agents=32, max_lanes=128
    )
    frame = result.per_sample
    assert frame.index.name == "sample_id" and len(frame) == 9 and frame.index.is_unique
    dataset = ShardDataset(shards, "mini_val")
    assert list(frame.index) == [s["sample_id"] for s in dataset.samples]
    future, mask = evaluation.targets(dataset)
    expected = compute_metrics(result.trajectories, result.probabilities, future, mask, ks=(1, 5))
    assert set(expected) == set(result.metrics)
    for name, value in expected.items():
        assert frame[name].mean() == pytest.approx(value, abs=1e-12)
        assert result.metrics[name] == pytest.approx(value, abs=1e-12)
    # by hand: the top mode is 2.5 m off (a miss both ways), the best of 5 is 0.5 m off
    np.testing.assert_allclose(frame["minADE_1"], 2.5, atol=1e-5)
    np.testing.assert_allclose(frame["minFDE_5"], 0.5, atol=1e-5)
    assert (frame["MR_nuscenes_1"] == 1.0).all() and (frame["MR_endpoint_1"] == 1.0).all()
    assert (frame["MR_nuscenes_5"] == 0.0).all() and (frame["MR_endpoint_5"] == 0.0).all()
    # brier at k=1: p~ = 1 after renormalising over the top 1 -> minFDE_1 exactly
    np.testing.assert_allclose(frame["brier_minFDE_1"], frame["minFDE_1"])
    np.testing.assert_allclose(frame["brier_minFDE_5"], 0.5 + (1 - 0.2) ** 2, atol=1e-5)


def test_caps_reach_the_predictor(shards: Path) -> None:
    predictor = Shifted()
    result = evaluation.evaluate_predictor(
        predictor, shards, "mini_val", 5, max_agents=2, max_lanes=3, batch_size=4
    )
    assert (result.max_agents, result.max_lanes) == (2, 3)
    assert predictor.shapes and all(a <= 2 and lanes <= 3 for a, lanes in predictor.shapes)
    wide = Shifted()
    evaluation.evaluate_predictor(wide, shards, "mini_val", 5, max_agents=32, max_lanes=128)
    assert max(lanes for _, lanes in wide.shapes) > 3


def test_offroad_floor_is_the_ground_truths_own_rate(shards: Path, tmp_path: Path) -> None:
    result = evaluation.evaluate_predictor(
        Shifted(), shards, "mini_val", 5, max_agents=32, max_lanes=128
    )
    # the fixture's drivable area is every lane buffered by 2.5 m: the truth stays inside
    assert result.offroad["offroad_floor"] == 0.0
    assert result.offroad["offroad_floor_per_location"] == {LOCATION: 0.0}
    assert (result.per_sample["gt_offroad"] == 0.0).all()
    assert result.per_sample["offroad"].mean() == pytest.approx(result.offroad["offroad_rate"])
    # a map that misses the road entirely: every true future is "off-road"
    broken = write_shard_folder(tmp_path / "broken", {"mini_val": 9})
    atomic_write_bytes(
        broken / "maps" / f"{LOCATION}.drivable.wkb", wkb.dumps(box(1e6, 1e6, 1e6 + 1, 1e6 + 1))
    )
    worse = evaluation.evaluate_predictor(
        Shifted(), broken, "mini_val", 5, max_agents=32, max_lanes=128
    )
    assert worse.offroad["offroad_floor"] == 1.0 and worse.offroad["offroad_rate"] == 1.0
    bare = write_shard_folder(tmp_path / "bare", {"mini_val": 3}, with_maps=False)
    none = evaluation.evaluate_predictor(Shifted(), bare, "mini_val", 5, max_agents=8, max_lanes=8)
    assert (
        none.offroad["offroad_rate"] is None
        and "no drivable-area map" in none.offroad["offroad_note"]
    )
    assert "gt_offroad" not in none.per_sample.columns


def test_hold_last_valid_keeps_only_valid_points() -> None:
    future = np.arange(12, dtype=np.float64).reshape(1, 6, 2)
    mask = np.array([[False, True, True, False, True, False]])
    held = evaluation._hold_last_valid(future, mask)
    assert held[0, :, 0].tolist() == [2.0, 2.0, 4.0, 4.0, 8.0, 8.0]


def test_global_trajectories_are_each_samples_own_frame(shards: Path) -> None:
    """The batched transform equals the per-sample ``schema.to_global``, to float64
    round-off, for every sample and mode."""
    from trajbench import schema

    dataset = ShardDataset(shards, "mini_val")
    rotations = {float(s["rotation"]) for s in dataset.samples}
    assert len(rotations) > 1  # the frames differ, so a shared frame would fail
    rng = np.random.default_rng(5)
    local = rng.normal(0.0, 30.0, (len(dataset), 3, 12, 2)).astype(np.float32)
    expected = np.stack(
        [
            schema.to_global(local[i], (s["origin_x"], s["origin_y"]), float(s["rotation"]))
            for i, s in enumerate(dataset.samples)
        ]
    )
    out = evaluation.global_trajectories(dataset, local)
    assert out.dtype == np.float64 and out.shape == local.shape
    np.testing.assert_allclose(out, expected, rtol=4e-16, atol=1e-12)


# ----------------------------------------------------------------- run directories


class StandIn(nn.Module):
    """A registered stand-in model: trained nothing, predicts the shifted truth."""

    def __init__(self) -> None:
        super().__init__()
        self.bias = nn.Parameter(torch.zeros(1))
        self.shifted = Shifted()

    def predict(self, batch: Batch, num_modes: int) -> Prediction:
        return self.shifted.predict(batch, num_modes)


experiment.register_model("evaluation-stand-in", lambda config: None, lambda values: StandIn())  # type: ignore[arg-type,return-value]


def _run_dir(tmp_path: Path, shards: Path, **manifest_changes: Any) -> Path:
    run = tmp_path / "run"
    model = StandIn()
    payload = {
        "format": experiment.CHECKPOINT_FORMAT,
        "model_name": "evaluation-stand-in",
        "model_config": {},
        "model": experiment.checkpoint_weights(model, []),
        "frozen": [],
        "frozen_digest": experiment.weights_digest(model, []),
        "epoch": 1,
    }
    (run / "checkpoints").mkdir(parents=True)
    torch.save(payload, run / "checkpoints" / "best.pt")
    manifest = json.loads((shards / "manifest.json").read_text())
    manifest.update(manifest_changes)
    atomic_write_json(
        run / "config.json",
        {
            "run": {
                "shards": str(shards),
                "model": "evaluation-stand-in",
                "variant": "full",
                "preset": "tiny",
                "k": 5,
                "seed": 0,
                "fraction": 1.0,
                "max_agents": 4,
                "max_lanes": 16,
                "batch_size": 4,
            },
            "model": {"backbone": "none (stand-in)"},
            "data": {"shards": str(shards), "manifest": manifest, "lane_segment_points": 10},
        },
    )
    return run


def test_evaluate_a_run_writes_per_sample_metrics(shards: Path, tmp_path: Path) -> None:
    run = _run_dir(tmp_path, shards)
    result = experiment.evaluate(run, split="mini_val")
    assert result["caps"] == {"max_agents": 4, "max_lanes": 16}
    assert result["offroad_floor"] == 0.0 and result["offroad_floor_per_location"] == {
        LOCATION: 0.0
    }
    frame = evaluation.read_per_sample(run / "per_sample_mini_val.parquet")
    assert len(frame) == 9 and frame.index.name == "sample_id"
    for name, value in result["metrics"].items():
        assert frame[name].mean() == pytest.approx(value, abs=1e-12)
    assert json.loads((run / "metrics_mini_val.json").read_text()) == result
    assert (run / "predictions_mini_val.parquet").is_file()
    assert not list(run.glob("*.tmp")) and not list(run.glob(".*tmp"))


@pytest.mark.parametrize(
    "change, message",
    [
        ({"lane_segment_points": 4}, "lane_segment_points"),
        ({"config": {"frame": "translate"}}, "frame"),
        ({"future_steps": 16}, "future_steps"),
    ],
)
def test_evaluate_refuses_shards_that_do_not_match_the_run(
    shards: Path, tmp_path: Path, change: dict[str, Any], message: str
) -> None:
    run = _run_dir(tmp_path, shards, **change)
    with pytest.raises(DataError, match=message) as error:
        experiment.evaluate(run, split="mini_val")
    text = str(error.value)
    assert str(shards) in text and str(run) in text and "\n" not in text
    assert not (run / "metrics_mini_val_best.json").exists()
    assert not (run / "per_sample_mini_val.parquet").exists()


def test_cli_evaluate_with_other_shards_exits_2(
    shards: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from trajbench import cli

    run = _run_dir(tmp_path, shards)
    # the run's own shards: the metrics, the off-road rate and its floor per location
    monkeypatch.setattr(
        sys, "argv", ["trajbench", "evaluate", "--run", str(run), "--split", "mini_val"]
    )
    with pytest.raises(SystemExit) as exit_info:
        cli.app()
    assert exit_info.value.code in (0, None)
    printed = json.loads(capsys.readouterr().out)
    assert printed["offroad_floor_per_location"] == {LOCATION: 0.0}
    assert printed["offroad_rate"] is not None and "minADE_1" in printed["metrics"]
    (run / "metrics_mini_val_best.json").unlink()  # evaluate names its files per checkpoint
    other = write_shard_folder(tmp_path / "four", {"mini_val": 3}, lane_segment_points=4)
    monkeypatch.setattr(
        sys,
        "argv",
        ["trajbench", "evaluate", "--run", str(run), "--split", "mini_val", "--shards", str(other)],
    )
    with pytest.raises(SystemExit) as exit_info:
        cli.app()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "do not match" in err and "lane_segment_points" in err
    assert not (run / "metrics_mini_val_best.json").exists()


def test_per_sample_matrix_aligns_by_sample_id() -> None:
    a = pd.DataFrame({"m": [1.0, 2.0, 3.0]}, index=pd.Index(["x", "y", "z"], name="sample_id"))
    b = pd.DataFrame({"m": [30.0, 10.0, 20.0]}, index=pd.Index(["z", "x", "y"], name="sample_id"))
    np.testing.assert_array_equal(
        evaluation.per_sample_matrix([a, b], "m"), [[1.0, 2.0, 3.0], [10.0, 20.0, 30.0]]
    )
    c = pd.DataFrame({"m": [1.0]}, index=pd.Index(["x"], name="sample_id"))
    with pytest.raises(DataError, match="different samples"):
        evaluation.per_sample_matrix([a, c], "m")
