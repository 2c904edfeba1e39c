"""Traj-LLM (``tiny``) and the baselines train and evaluate on AV2 shards at K = 6 (CPU).

The data: ``trajbench synth --format av2`` (its files read back by av2's loaders), then
``convert --source av2``; the model's lengths come from the shards' grid (50 + 60).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from trajbench import schema
from trajbench.baselines import get_baseline
from trajbench.converters.av2 import convert_av2
from trajbench.converters.av2.synthetic import Av2SynthConfig, write_av2_dataset
from trajbench.core.errors import DataError
from trajbench.data import ShardDataset
from trajbench.eval.evaluation import evaluate_predictor
from trajbench.harness.experiment import RunConfig, evaluate, train
from trajbench.interface import Prediction

K = 6


@pytest.fixture(scope="module")
def av2_shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("av2") / "root"
    write_av2_dataset(root, Av2SynthConfig(train=16, val=6, test=2, seed=3))
    out = tmp_path_factory.mktemp("av2") / "shards"
    convert_av2(root, out)
    return out


def test_synthetic_files_read_with_av2(tmp_path: Path) -> None:
    serialization = pytest.importorskip("av2.datasets.motion_forecasting.scenario_serialization")
    map_api = pytest.importorskip("av2.map.map_api")
    write_av2_dataset(tmp_path, Av2SynthConfig(train=1, val=0, test=1))
    for split, steps in (("train", 110), ("test", 50)):
        folder = next((tmp_path / split).iterdir())
        scenario = serialization.load_argoverse_scenario_parquet(
            folder / f"scenario_{folder.name}.parquet"
        )
        focal = next(t for t in scenario.tracks if t.track_id == scenario.focal_track_id)
        assert scenario.scenario_id == folder.name and len(focal.object_states) == steps
        assert len(scenario.timestamps_ns) == 110
        static_map = map_api.ArgoverseStaticMap.from_json(
            folder / f"log_map_archive_{folder.name}.json"
        )
        assert len(static_map.vector_lane_segments) == 16
        assert static_map.get_scenario_vector_drivable_areas()


class Stationary:
    """The trivial baseline: every mode stays at the current position."""

    def predict(self, batch, num_modes: int) -> Prediction:  # type: ignore[no-untyped-def]
        b, f = batch.future.shape[:2]
        return Prediction(
            trajectories=torch.zeros(b, num_modes, f, 2),
            probabilities=torch.full((b, num_modes), 1.0 / num_modes),
        )


def _metrics(predictor: object, shards: Path) -> dict[str, float]:
    result = evaluate_predictor(predictor, shards, "val", K, max_agents=8, max_lanes=16)
    return {k: float(v) for k, v in result.metrics.items() if isinstance(v, (int, float))}


def test_baselines_evaluate_on_the_av2_grid(av2_shards: Path) -> None:
    dataset = ShardDataset(av2_shards, "val", 8, 16)
    assert dataset.grid == schema.AV2_GRID
    batch = next(dataset.batches(4))
    assert batch.agent_history.shape[2] == 50 and batch.future.shape[1] == 60
    assert batch.step_s == pytest.approx(0.1)
    still = _metrics(Stationary(), av2_shards)
    for name in ("constant_velocity", "constant_velocity_heading", "lane_following"):
        numbers = _metrics(get_baseline(name), av2_shards)
        assert np.isfinite(numbers[f"minADE_{K}"]), name
        assert numbers[f"minFDE_{K}"] < 0.5 * still[f"minFDE_{K}"], name


def test_trajllm_tiny_trains_and_beats_the_trivial_baseline(
    av2_shards: Path, tmp_path: Path
) -> None:
    config = RunConfig.from_dict(
        dict(
            shards=str(av2_shards),
            out=str(tmp_path / "run"),
            k=K,
            preset="tiny",
            steps=40,
            batch_size=8,
            eval_every=20,
            lr=3e-3,
            seed=0,
            max_agents=8,
            max_lanes=16,
            threads=1,
            train_split="train",
            select_split="none",
            report_split="val",
        )
    )
    run = train(config, progress=False)
    record = json.loads((run / "config.json").read_text())
    assert record["model"]["config"]["history_steps"] == 50
    assert record["model"]["config"]["future_steps"] == 60
    assert record["data"]["manifest"]["time_grid"] == schema.AV2_GRID.to_json()
    history = json.loads((run / "metrics.json").read_text())["evaluations"]
    assert history[-1]["train"]["total"] < history[0]["train"]["total"]
    output = evaluate(run, split="val")
    trained = output["metrics"][f"minADE_{K}"]
    assert trained < _metrics(Stationary(), av2_shards)[f"minADE_{K}"]


def test_evaluate_refuses_shards_of_another_grid(av2_shards: Path, tmp_path: Path) -> None:
    from tests.shard_fixtures import write_shard_folder

    nuscenes = write_shard_folder(tmp_path / "nuscenes", {"train": 8, "val": 8})
    config = RunConfig.from_dict(
        dict(
            shards=str(nuscenes),
            out=str(tmp_path / "run"),
            k=K,
            preset="tiny",
            steps=1,
            batch_size=8,
            eval_every=1,
            max_agents=8,
            max_lanes=16,
            threads=1,
            train_split="train",
            select_split="none",
            report_split="val",
        )
    )
    run = train(config, progress=False)
    with pytest.raises(DataError, match="history_steps 50 here, 5 in the run"):
        evaluate(run, split="val", shards=av2_shards)
