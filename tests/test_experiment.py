"""trajbench.harness.experiment: training runs, resume, determinism, checkpoints, evaluate, errors.

The Traj-LLM runs use the real model (tiny preset, pretrained MiniLM, offline) on a
tiny fixture (16 train / 8 selection (train_val) / 8 report (mini_val) samples, at most
16 lane segments, 4 steps of batch 8 = 2 epochs, an evaluation every 2 steps); the
"beats constant velocity" check uses the LSTM baseline, trained by the same trainer,
on 64 / 24 / 24.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from shard_fixtures import write_shard_folder
from split_fixtures import write_split_folder

from trajbench import schema
from trajbench.core.errors import ConfigError, DataError
from trajbench.data import ShardDataset
from trajbench.eval.metrics import compute_metrics
from trajbench.harness.experiment import (
    RunConfig,
    epoch_indices,
    evaluate,
    load_checkpoint,
    train,
)
from trajbench.harness.options import TrainingOptions

SMALL = {"mini_train": 16, "train_val": 8, "mini_val": 8}


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_split_folder(tmp_path_factory.mktemp("shards"), SMALL)


def _config(shards: Path, out: Path, **overrides: Any) -> RunConfig:
    values: dict[str, Any] = dict(
        shards=str(shards),
        out=str(out),
        steps=4,
        batch_size=8,
        eval_every=2,
        seed=0,
        max_agents=8,
        max_lanes=16,
        threads=1,
    )
    values.update(overrides)
    return RunConfig.from_dict(values)  # per-run fields and training options, flat


def _history(run: Path) -> list[dict[str, Any]]:
    """Per-evaluation numbers, without wall-clock fields."""
    rows = json.loads((run / "metrics.json").read_text())["evaluations"]
    return [
        {k: v for k, v in r.items() if k not in ("seconds", "train_samples_per_second")}
        for r in rows
    ]


def _weights(run: Path, name: str = "last") -> dict[str, torch.Tensor]:
    return load_checkpoint(run / "checkpoints" / f"{name}.pt")["model"]


@pytest.fixture(scope="module")
def straight(shards: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return train(_config(shards, tmp_path_factory.mktemp("runs") / "straight"), progress=False)


def test_run_directory_layout_and_loss_falls(straight: Path, shards: Path) -> None:
    for name in ("config.json", "env.json", "metrics.csv", "metrics.json", "DONE"):
        assert (straight / name).is_file(), name
    assert not list(straight.rglob("*.tmp"))
    history = _history(straight)
    assert [r["step"] for r in history] == [2, 4] and [r["epoch"] for r in history] == [1, 2]
    assert history[-1]["train"]["total"] < history[0]["train"]["total"]
    assert set(history[0]["train"]) == {"total", "reg", "cls", "lane"}
    assert {"minADE_5", "minFDE_5", "MR_endpoint_5", "MR_nuscenes_5"} <= set(history[0]["select"])

    record = json.loads((straight / "config.json").read_text())
    training = record["run"]["training"]
    assert training["train_split"] == "mini_train" and training["report_split"] == "mini_val"
    assert (
        training["select_split"] == "train_val" and record["data"]["selection_split"] == "train_val"
    )
    assert training["steps"] == 4 and record["run"]["top_c"] == 2
    assert training["lr_schedule"] == "warmup_cosine" and training["grad_clip"] == 1.0
    assert record["training"]["steps_per_epoch"] == 2 and record["training"]["epochs"] == 2
    assert "decoder.mode_queries" in record["training"]["no_decay_parameters"]
    assert record["model"]["config"]["num_modes"] == 5
    assert "minilm" in record["model"]["backbone"]
    assert record["data"]["train_samples_used"] == 16 and record["data"]["selection_samples"] == 8
    assert record["data"]["manifest"]["source"] == "fixture"
    assert record["git_commit"]

    done = json.loads((straight / "DONE").read_text())
    best = min(history, key=lambda r: r["select"]["minADE_5"])
    assert done["best_step"] == best["step"] and done["best_metrics"] == best["select"]
    assert done["final_metrics"] == history[-1]["select"] and done["final_step"] == 4
    assert done["selection_split"] == "train_val" and done["report_split"] == "mini_val"
    assert done["early_stopped"] is False
    # evaluations at steps 2 and 4 only: too few for the rule (two on each side of 0.8 S)
    assert done["converged"] is None and done["convergence"]["too_short"] is True
    best_ckpt = load_checkpoint(straight / "checkpoints" / "best.pt")
    assert best_ckpt["step"] == best["step"]

    csv_lines = (straight / "metrics.csv").read_text().splitlines()
    header = csv_lines[0].split(",")
    assert (
        len(csv_lines) == 3
        and "select_minADE_5" in header
        and header[:3] == ["step", "epoch", "lr"]
    )
    env = json.loads((straight / "env.json").read_text())
    assert env["torch"] == torch.__version__ and env["device"] == "cpu"
    # the unpinned packages that change the numbers are recorded with their versions
    from importlib import metadata

    assert env["packages"]["transformers"] == metadata.version("transformers")
    assert env["packages"]["mambapy"] == metadata.version("mambapy")


def test_checkpoints_load_with_weights_only(straight: Path) -> None:
    for name in ("best", "last"):
        payload = torch.load(
            straight / "checkpoints" / f"{name}.pt", map_location="cpu", weights_only=True
        )
        assert payload["model_name"] == "trajllm"
        assert all(isinstance(t, torch.Tensor) for t in payload["model"].values())
        # frozen pretrained weights are stored as a digest, not copied
        assert payload["frozen"] and not set(payload["frozen"]) & set(payload["model"])
    last = torch.load(straight / "checkpoints" / "last.pt", weights_only=True)
    assert last["step"] == 4 and last["epoch"] == 2 and len(last["history"]) == 2
    assert {"torch", "numpy", "python"} <= set(last["rng"])
    assert last["optimizer"]["state"]


def test_same_seed_same_run(straight: Path, shards: Path, tmp_path: Path) -> None:
    again = train(_config(shards, tmp_path / "again"), progress=False)
    assert _history(again) == _history(straight)
    a, b = _weights(straight), _weights(again)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_resume_ends_where_an_uninterrupted_run_ends(
    straight: Path, shards: Path, tmp_path: Path
) -> None:
    config = _config(shards, tmp_path / "killed")
    train(config, progress=False, stop_after_step=2)  # "killed" after the evaluation at step 2
    assert not (tmp_path / "killed" / "DONE").exists()
    assert load_checkpoint(tmp_path / "killed" / "checkpoints" / "last.pt")["step"] == 2
    with pytest.raises(ConfigError, match="unfinished run"):
        train(config, progress=False)
    with pytest.raises(ConfigError, match="lr"):
        train(_config(shards, tmp_path / "killed", lr=0.5), resume=True, progress=False)
    train(config, resume=True, progress=False)
    assert _history(tmp_path / "killed") == _history(straight)
    a, b = _weights(straight), _weights(tmp_path / "killed")
    assert all(torch.equal(a[k], b[k]) for k in a)
    done = json.loads((tmp_path / "killed" / "DONE").read_text())
    assert done["final_metrics"] == json.loads((straight / "DONE").read_text())["final_metrics"]


def test_resume_in_the_middle_of_an_epoch_is_bit_identical(shards: Path, tmp_path: Path) -> None:
    """Evaluations every step: killed after step 3 (half-way through epoch 2)."""
    whole = train(_config(shards, tmp_path / "whole", eval_every=1), progress=False)
    config = _config(shards, tmp_path / "half", eval_every=1)
    train(config, progress=False, stop_after_step=3)
    assert load_checkpoint(tmp_path / "half" / "checkpoints" / "last.pt")["step"] == 3
    train(config, resume=True, progress=False)
    assert _history(tmp_path / "half") == _history(whole)
    a, b = _weights(whole), _weights(tmp_path / "half")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_killed_between_last_pt_and_metrics_json_resumes_to_complete_metrics(
    straight: Path, shards: Path, tmp_path: Path
) -> None:
    """A kill after last.pt of the final evaluation but before metrics.json and DONE
    the resumed run rewrites metrics.json/csv from last.pt's history."""
    import shutil

    run = tmp_path / "cut"
    shutil.copytree(straight, run)
    (run / "DONE").unlink()
    stale = json.loads((run / "metrics.json").read_text())
    stale["evaluations"] = stale["evaluations"][:1]  # as written at the previous evaluation
    (run / "metrics.json").write_text(json.dumps(stale))
    (run / "metrics.csv").write_text("\n".join((run / "metrics.csv").read_text().splitlines()[:2]))
    config = _config(shards, run)
    train(config, resume=True, progress=False)
    assert _history(run) == _history(straight)
    assert (run / "metrics.csv").read_text().count("\n") == 3
    assert json.loads((run / "DONE").read_text())["final_step"] == 4


def test_finished_run_is_not_overwritten(straight: Path, shards: Path) -> None:
    config = _config(shards, straight)
    with pytest.raises(ConfigError, match="finished run"):
        train(config, progress=False)
    before = (straight / "DONE").read_text()
    assert train(config, resume=True, progress=False) == straight  # nothing to do
    assert (straight / "DONE").read_text() == before


def test_evaluate_writes_predictions_that_invert_to_the_agent_frame(
    straight: Path, shards: Path
) -> None:
    result = evaluate(straight, split="mini_val")
    assert result["num_samples"] == 8 and result["provenance"]["checkpoint"] == "best"
    assert (
        result["provenance"]["checkpoint_step"]
        == json.loads((straight / "DONE").read_text())["best_step"]
    )
    assert result["provenance"]["preset"] == "tiny" and "minilm" in result["provenance"]["backbone"]
    assert result["offroad_rate"] is not None and 0.0 <= result["offroad_rate"] <= 1.0
    assert result["provenance"]["run_finished"] is True
    assert json.loads((straight / "metrics_mini_val.json").read_text()) == result

    table = pq.read_table(straight / "predictions_mini_val.parquet").to_pandas()
    assert len(table) == 8 * 5
    dataset = ShardDataset(shards, "mini_val")
    by_id = {s["sample_id"]: s for s in dataset.samples}
    trajectories, probabilities = [], []
    for sample_id, rows in table.groupby("sample_id", sort=False):
        sample = by_id[sample_id]
        assert list(rows["mode"]) == [0, 1, 2, 3, 4]
        assert np.all(np.diff(rows["probability"].to_numpy()) <= 0)  # mode 0 = most probable
        local = np.stack(rows["trajectory"].to_numpy()).reshape(5, -1, 2)
        world = np.stack(rows["trajectory_global"].to_numpy()).reshape(5, -1, 2)
        back = schema.to_local(world, (sample["origin_x"], sample["origin_y"]), sample["rotation"])
        np.testing.assert_allclose(back, local, atol=1e-4)
        trajectories.append(local)
        probabilities.append(rows["probability"].to_numpy())
    # the written predictions reproduce the written metrics
    future = np.stack([by_id[i]["target_future"] for i in table["sample_id"].unique()])
    again = compute_metrics(np.stack(trajectories), np.stack(probabilities), future, ks=(5,))
    assert again["minADE_5"] == pytest.approx(result["metrics"]["minADE_5"], abs=1e-4)


def test_evaluate_without_maps_says_so(straight: Path, tmp_path: Path) -> None:
    bare = write_shard_folder(tmp_path / "bare", SMALL, seed=3, with_maps=False)
    result = evaluate(straight, split="mini_val", shards=bare, checkpoint="last")
    assert result["offroad_rate"] is None and "no drivable-area map" in result["offroad_note"]
    assert result["provenance"]["checkpoint_epoch"] == 2
    with pytest.raises(ConfigError, match="no split"):
        evaluate(straight, split="val", shards=bare)


@pytest.fixture(scope="module")
def larger_shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_split_folder(
        tmp_path_factory.mktemp("larger"), {"mini_train": 64, "train_val": 24, "mini_val": 24}
    )


def _constant_velocity_ade(root: Path, split: str = "train_val") -> float:
    """minADE of one mode that repeats the last history displacement, on ``split``."""
    val = ShardDataset(root, split)
    history_xy = np.stack([s["target_history"] for s in val.samples]).astype(np.float64)
    future = np.stack([s["target_future"] for s in val.samples]).astype(np.float64)
    velocity = history_xy[:, -1] - history_xy[:, -2]
    steps = np.arange(1, schema.FUTURE_STEPS + 1, dtype=np.float64)
    cv = history_xy[:, -1, None] + steps[None, :, None] * velocity[:, None]
    return float(np.linalg.norm(cv - future, axis=-1).mean())


@pytest.mark.parametrize("model", ["lstm", "lstm_cv"])
def test_lstm_beats_constant_velocity(larger_shards: Path, tmp_path: Path, model: str) -> None:
    """The trainer makes a learned model better than extrapolating the last displacement
    (``lstm_cv``, anchored on that extrapolation, too: it must learn departures that help)."""
    run = train(
        RunConfig(
            shards=str(larger_shards),
            out=str(tmp_path / model),
            model=model,
            training=TrainingOptions(steps=80, batch_size=8, lr=3e-3, threads=1),
        ),
        progress=False,
    )
    history = _history(run)
    assert history[-1]["train"]["total"] < history[0]["train"]["total"]
    best = min(r["select"]["minADE_5"] for r in history)  # selected on train_val
    assert best < _constant_velocity_ade(larger_shards)
    assert evaluate(run, split="train_val")["metrics"]["minADE_5"] == pytest.approx(best)
    assert evaluate(run, split="mini_val")["metrics"]["minADE_5"] < _constant_velocity_ade(
        larger_shards, "mini_val"
    )


@pytest.mark.slow
def test_trajllm_beats_constant_velocity(larger_shards: Path, tmp_path: Path) -> None:
    """Traj-LLM (tiny, pretrained MiniLM) learns the fixture within 24 steps (3 epochs) at
    a constant lr without gradient clipping: the training loss falls, and its best
    selection minADE_5 (the step best.pt keeps) is below its first evaluation's and below
    constant velocity's."""
    run = train(
        RunConfig(
            shards=str(larger_shards),
            out=str(tmp_path / "trajllm"),
            training=TrainingOptions(
                steps=24,
                batch_size=8,
                lr=3e-3,
                lr_schedule="constant",
                grad_clip=0.0,
                eval_every=4,
                threads=1,
            ),
        ),
        progress=False,
    )
    history = _history(run)
    assert [r["step"] for r in history] == [4, 8, 12, 16, 20, 24]
    assert history[-1]["train"]["total"] < history[0]["train"]["total"]
    best = min(r["select"]["minADE_5"] for r in history)
    assert best < history[0]["select"]["minADE_5"]  # learning, not only the anchor
    cv = _constant_velocity_ade(larger_shards)
    assert best < cv, (best, cv)


def test_rng_state_round_trips_through_a_weights_only_checkpoint(tmp_path: Path) -> None:
    import random

    from trajbench.harness.experiment.checkpoint import _rng_state, _set_rng_state

    torch.manual_seed(1)
    np.random.seed(2)
    random.seed(3)
    torch.save({"rng": _rng_state()}, tmp_path / "rng.pt")
    first = (torch.rand(3), np.random.rand(3), [random.random() for _ in range(3)])
    _set_rng_state(torch.load(tmp_path / "rng.pt", weights_only=True)["rng"])
    second = (torch.rand(3), np.random.rand(3), [random.random() for _ in range(3)])
    assert torch.equal(first[0], second[0])
    assert np.array_equal(first[1], second[1]) and first[2] == second[2]


def test_epoch_indices_partition_a_seeded_permutation() -> None:
    order = epoch_indices(10, seed=1, epoch=0)
    assert sorted(order) == list(range(10))
    assert order == epoch_indices(10, seed=1, epoch=0) != epoch_indices(10, seed=1, epoch=1)
    assert epoch_indices(10, seed=0, epoch=1) != epoch_indices(10, seed=1, epoch=0)
    ranks = [epoch_indices(10, seed=1, epoch=2, rank=r, world=3) for r in range(3)]
    assert all(len(r) == 4 for r in ranks) and set(sum(ranks, [])) == set(range(10))


@pytest.mark.parametrize(
    ("overrides", "error", "message"),
    [
        ({"variant": "no_wings"}, ConfigError, "variant"),
        ({"k": 0}, ConfigError, "k "),
        ({"fraction": 0.0}, ConfigError, "fraction"),
        ({"fraction": 1.5}, ConfigError, "fraction"),
        ({"preset": "huge"}, ConfigError, "preset"),
        ({"model": "transformer"}, ConfigError, "model"),
        ({"model": "lstm", "variant": "no_lane"}, ConfigError, "trajllm model only"),
        ({"device": "tpu"}, ConfigError, "device"),
        ({"train_split": "train"}, ConfigError, "no train split"),
        ({"shards": "/nonexistent/shards"}, DataError, "does not exist"),
    ],
)
def test_bad_options_raise_clear_errors(
    overrides: dict[str, Any], error: type[Exception], message: str, shards: Path, tmp_path: Path
) -> None:
    values: dict[str, Any] = {"shards": shards, **overrides}
    with pytest.raises(error, match=message):
        train(_config(values.pop("shards"), tmp_path / "run", **values), progress=False)
    assert not (tmp_path / "run").exists()


def test_out_that_is_not_a_run_is_refused(shards: Path, tmp_path: Path) -> None:
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not a trajbench run directory"):
        train(_config(shards, tmp_path / "busy"), progress=False)


def test_k10_follows_the_top_c_rule_and_fraction_is_nested(shards: Path, tmp_path: Path) -> None:
    run = train(_config(shards, tmp_path / "k10", k=10, steps=1, fraction=0.5), progress=False)
    record = json.loads((run / "config.json").read_text())
    assert record["run"]["top_c"] == 4 and record["model"]["config"]["num_modes"] == 10
    assert record["data"]["train_samples_used"] == math.ceil(0.5 * 16)
    assert "minADE_10" in _history(run)[0]["select"]


def test_cli_train_and_evaluate(shards: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from trajbench.cli import _app

    runner = CliRunner()
    out = tmp_path / "cli"
    args = [
        "train",
        "--shards",
        str(shards),
        "--out",
        str(out),
        "--steps",
        "2",
        "--batch-size",
        "8",
        "--threads",
        "1",
        "--quiet",
    ]
    result = runner.invoke(_app, args)
    assert result.exit_code == 0, result.output
    assert (out / "DONE").is_file()
    again = runner.invoke(_app, args)
    assert isinstance(again.exception, ConfigError) and "finished run" in str(again.exception)
    result = runner.invoke(_app, ["evaluate", "--run", str(out), "--split", "mini_val"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["num_samples"] == 8  # the checkpoint line is on stderr
