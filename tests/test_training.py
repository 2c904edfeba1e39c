"""trajbench.harness.options and the step-based trainer: schedule, convergence rule, weight-decay
exclusions, selection on its own split, few-shot step budgets, bad input, bf16, device.

Runs use the tiny preset on the synthetic fixture (16 train, 8 selection, 8 report
samples, batch 8, a few steps), one thread.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
from shard_fixtures import make_sample
from split_fixtures import POINTS, PREFIX, SPLITS, write_split_folder
from typer.testing import CliRunner

from trajbench import schema
from trajbench.core.errors import ConfigError
from trajbench.harness.experiment import RunConfig, load_checkpoint, resolve_device, train
from trajbench.harness.options import (
    TrainingOptions,
    converged,
    fewshot_steps,
    lr_at,
    named_trainable,
    no_decay,
    parameter_groups,
)


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_split_folder(tmp_path_factory.mktemp("sel"), with_maps=False)


def _config(shards: Path, out: Path, **training: Any) -> RunConfig:
    values: dict[str, Any] = dict(
        steps=4, batch_size=8, eval_every=1, max_agents=8, max_lanes=16, threads=1
    )
    values.update(training)
    return RunConfig(str(shards), str(out), training=TrainingOptions(**values))


# ----------------------------------------------------------------------- schedule


def test_warmup_cosine_lr_matches_the_formula() -> None:
    lr, steps, warmup = 1e-3, 100, 10
    assert lr_at(0, lr, steps, warmup, "warmup_cosine") == pytest.approx(lr * 1 / 10)
    assert lr_at(4, lr, steps, warmup, "warmup_cosine") == pytest.approx(lr * 5 / 10)
    assert lr_at(9, lr, steps, warmup, "warmup_cosine") == pytest.approx(lr)
    assert lr_at(10, lr, steps, warmup, "warmup_cosine") == pytest.approx(lr)  # cos(0)
    # halfway through the cosine part: 0.5 * (1 + cos(pi / 2)) = 0.5
    assert lr_at(55, lr, steps, warmup, "warmup_cosine") == pytest.approx(lr * 0.5)
    assert lr_at(99, lr, steps, warmup, "warmup_cosine") == pytest.approx(
        lr * 0.5 * (1 + math.cos(math.pi * 89 / 90))
    )
    assert lr_at(0, lr, steps, warmup, "cosine") == pytest.approx(lr)  # no warmup
    assert lr_at(50, lr, steps, warmup, "cosine") == pytest.approx(lr * 0.5)
    assert lr_at(70, lr, steps, warmup, "constant") == lr
    resolved = TrainingOptions(steps=200).resolved()
    assert resolved.warmup_steps == 10 and resolved.eval_every == 10  # 5 %, steps / 20
    assert TrainingOptions(steps=200, lr_schedule="cosine").resolved().warmup_steps == 0


def test_the_trainer_uses_the_schedule(shards: Path, tmp_path: Path) -> None:
    run = train(_config(shards, tmp_path / "lr", steps=4, warmup_steps=2, lr=1e-3), progress=False)
    rows = json.loads((run / "metrics.json").read_text())["evaluations"]
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    expected = [lr_at(s, 1e-3, 4, 2, "warmup_cosine") for s in range(4)]
    assert [r["lr"] for r in rows] == pytest.approx(expected)
    assert [r["epoch"] for r in rows] == [0.5, 1.0, 1.5, 2.0]  # 2 steps per epoch


# ----------------------------------------------------------------------- converged


def test_converged_on_hand_made_curves() -> None:
    steps = [100, 200, 300, 400, 500]
    # best up to 0.8 * 500 = 400 is 2.00; overall 1.97: 1.5 % better -> converged
    assert converged(steps, [3.0, 2.2, 2.05, 2.0, 1.97], 500)
    # still falling: 1.90 is 5 % below 2.00 -> not converged
    assert not converged(steps, [3.0, 2.2, 2.05, 2.0, 1.90], 500)
    # a tail that got worse is converged (nothing left to gain)
    assert converged(steps, [3.0, 2.0, 2.1, 2.2, 2.3], 500)
    # exactly 2 % is not < 2 %
    assert not converged([400, 500], [1.0, 0.98], 500)
    # negative values (a loss): relative to |early|
    assert converged([400, 500], [-1.0, -1.01], 500)
    assert not converged([400, 500], [-1.0, -1.1], 500)
    # nothing evaluated at or before 0.8 S, or only non-finite values there
    assert not converged([500], [1.0], 500)
    assert not converged([100, 500], [math.nan, 1.0], 500)


# ----------------------------------------------------------------------- weight decay


def test_decay_exclusion_rule_on_parameter_names() -> None:
    excluded = [
        ("encoder.layers.0.agent_self.in_proj_bias", 1, "MultiheadAttention"),
        ("encoder.layers.0.lane_norm.weight", 1, "LayerNorm"),
        ("decoder.mode_queries", 2, "TrajectoryDecoder"),
        ("decoder.candidate_step", 2, "TrajectoryDecoder"),
        ("backbone.wte.weight", 2, "Embedding"),
        ("lane.layers.0.block.A_log", 2, "MambaBlock"),
        ("lane.layers.0.block.D", 1, "MambaBlock"),
        ("head.step_embedding", 2, "Head"),
        ("norm.weight", 2, "RMSNorm"),
        ("bn.weight", 2, "BatchNorm1d"),
    ]
    decayed = [
        ("interaction.backbone.encoder.layer.0.attention.self.query.lora_A.0", 2, "ParameterList"),
        ("decoder.candidate_embed.net.0.weight", 2, "Linear"),
        ("encoder.agent_gru.cell.weight_ih", 2, "GRUCell"),
        ("lane.layers.0.block.in_proj.weight", 2, "Linear"),
        ("encoder.layers.0.agent_self.in_proj_weight", 2, "MultiheadAttention"),
    ]
    assert all(no_decay(n, d, t) for n, d, t in excluded), [
        n for n, d, t in excluded if not no_decay(n, d, t)
    ]
    assert not any(no_decay(n, d, t) for n, d, t in decayed), [
        n for n, d, t in decayed if no_decay(n, d, t)
    ]


def test_parameter_groups_of_the_tiny_model() -> None:
    from trajllm.model import build_model
    from trajllm.presets import preset

    model = build_model(preset("tiny"))
    named = named_trainable(model)
    groups, names = parameter_groups(named, 0.01, exclusions=True)
    assert groups[0]["weight_decay"] == 0.01 and groups[1]["weight_decay"] == 0.0
    assert "decoder.mode_queries" in names and "decoder.candidate_step" in names
    assert "encoder.layers.0.lane_norm.weight" in names
    assert not any("lora_" in n for n in names)  # LoRA matrices keep their decay
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    assert sum(p.numel() for g in groups for p in g["params"]) == trainable
    off, none = parameter_groups(named, 0.01, exclusions=False)
    assert none == [] and len(off) == 1 and len(off[0]["params"]) == len(named)


# ----------------------------------------------------------------------- selection


def test_selection_split_picks_the_checkpoint_and_report_split_is_not_used(
    shards: Path, tmp_path: Path
) -> None:
    run = train(_config(shards, tmp_path / "sel"), progress=False)
    record = json.loads((run / "config.json").read_text())
    assert record["data"]["selection_split"] == "train_val"
    assert record["data"]["report_split"] == "mini_val"
    assert record["data"]["selection_samples"] == 8
    done = json.loads((run / "DONE").read_text())
    assert done["selection_split"] == "train_val" and done["report_split"] == "mini_val"
    assert done["reported_checkpoint"] == "best"
    # evaluations at steps 1-4: one after 0.8 S, too few for the convergence rule
    assert done["converged"] is None and done["convergence"]["too_short"] is True
    rows = json.loads((run / "metrics.json").read_text())["evaluations"]
    best = min(rows, key=lambda r: r["select"]["minADE_5"])  # first on ties
    assert done["best_step"] == best["step"]
    assert load_checkpoint(run / "checkpoints" / "best.pt")["step"] == best["step"]
    # the selection metrics are the selection split's: evaluating the best checkpoint on
    # train_val reproduces them, and mini_val (reported) gives other numbers
    from trajbench.harness.experiment import evaluate

    on_select = evaluate(run, split="train_val")
    assert on_select["metrics"]["minADE_5"] == pytest.approx(best["select"]["minADE_5"])
    on_report = evaluate(run, split="mini_val")
    assert on_report["metrics"]["minADE_5"] != pytest.approx(best["select"]["minADE_5"])


def test_per_sample_selection_record_matches_the_mean_curve_and_resumes(
    shards: Path, tmp_path: Path
) -> None:
    """selection_per_sample.npz has one row per evaluation whose mean is that evaluation's
    selection minADE_5; a resume keeps the rows up to the resumed step and adds the rest."""
    import numpy as np

    from trajbench.harness.experiment.selection_record import read_selection_record

    run = train(_config(shards, tmp_path / "rec"), progress=False)
    rows = json.loads((run / "metrics.json").read_text())["evaluations"]
    record = read_selection_record(run / "selection_per_sample.npz")
    assert list(record["step"]) == [r["step"] for r in rows] == [1, 2, 3, 4]
    assert record["sample_id"].shape == (8,) and record["minADE_5"].shape == (4, 8)
    assert record["minADE_1"].shape == (4, 8)
    assert (record["minADE_1"] >= record["minADE_5"] - 1e-9).all()
    means = record["minADE_5"].mean(axis=1)
    assert means == pytest.approx([r["select"]["minADE_5"] for r in rows])
    # stopped after step 2 and resumed: same rows as the uninterrupted run
    cut = _config(shards, tmp_path / "cut")
    train(cut, progress=False, stop_after_step=2)
    assert list(read_selection_record(Path(cut.out) / "selection_per_sample.npz")["step"]) == [
        1,
        2,
    ]
    resumed = read_selection_record(
        train(cut, resume=True, progress=False) / "selection_per_sample.npz"
    )
    assert list(resumed["step"]) == [1, 2, 3, 4]
    np.testing.assert_allclose(resumed["minADE_5"], record["minADE_5"])


def test_without_a_selection_split_the_last_checkpoint_is_reported(
    shards: Path, tmp_path: Path
) -> None:
    run = train(_config(shards, tmp_path / "nosel", select_split="none"), progress=False)
    done = json.loads((run / "DONE").read_text())
    assert done["selection"] == "none (last checkpoint)" and done["selection_split"] is None
    assert done["reported_checkpoint"] == "last" and done["best_step"] == 4
    assert done["convergence"]["metric"].startswith("training loss")
    best = load_checkpoint(run / "checkpoints" / "best.pt")
    last = load_checkpoint(run / "checkpoints" / "last.pt")
    assert best["step"] == last["step"] == 4
    assert all(torch.equal(best["model"][n], last["model"][n]) for n in last["model"])
    rows = json.loads((run / "metrics.json").read_text())["evaluations"]
    assert all(r["select"] is None for r in rows)


def test_early_stopping_stops_at_patience(shards: Path, tmp_path: Path) -> None:
    """lr 0.5 overshoots, so the selection minADE stops improving well before the budget;
    with evaluations every step and a patience of 2 steps the run stops at the first
    evaluation 2 steps after its best one (no improvement in between) and reports the best."""
    run = train(
        _config(shards, tmp_path / "early", steps=12, lr=0.5, early_stopping_patience=2),
        progress=False,
    )
    done = json.loads((run / "DONE").read_text())
    rows = json.loads((run / "metrics.json").read_text())["evaluations"]
    values = [r["select"]["minADE_5"] for r in rows]
    best = min(range(len(values)), key=lambda i: (values[i], i))  # first lowest
    assert done["early_stopped"] is True
    assert [r["step"] for r in rows] == list(range(1, len(rows) + 1))
    assert done["best_step"] == rows[best]["step"]
    assert done["final_step"] == done["best_step"] + 2 < 12
    assert all(v >= values[best] for v in values[best + 1 :])
    assert load_checkpoint(run / "checkpoints" / "best.pt")["step"] == done["best_step"]
    assert done["convergence"]["horizon_steps"] == done["final_step"]  # judged on the steps run


def test_decay_exclusions_switch_reaches_the_optimizer(shards: Path, tmp_path: Path) -> None:
    on = train(_config(shards, tmp_path / "on", steps=1), progress=False)
    off = train(_config(shards, tmp_path / "off", steps=1, decay_exclusions=False), progress=False)
    excluded = json.loads((on / "config.json").read_text())["training"]["no_decay_parameters"]
    assert "decoder.mode_queries" in excluded and "encoder.layers.0.lane_norm.bias" in excluded
    assert json.loads((off / "config.json").read_text())["training"]["no_decay_parameters"] == []


# ----------------------------------------------------------------------- few-shot budgets


def test_fewshot_budget_modes() -> None:
    assert [fewshot_steps(400, f, "equal") for f in (0.1, 0.5, 1.0)] == [400, 400, 400]
    assert [fewshot_steps(400, f, "proportional") for f in (0.1, 0.5, 1.0)] == [40, 200, 400]
    with pytest.raises(ConfigError, match="fewshot-budget"):
        fewshot_steps(400, 0.5, "double")


# ----------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--steps", "0"], "--steps must be an integer >= 1"),
        (["--steps", "-3"], "--steps must be an integer >= 1"),
        (["--lr", "inf"], "--lr must be a finite number > 0"),
        (["--lr", "nan"], "--lr must be a finite number > 0"),
        (["--weight-decay", "-0.1"], "--weight-decay"),
        (["--lr-schedule", "step"], "--lr-schedule"),
        (["--precision", "fp8"], "--precision"),
        (["--precision", "fp16", "--device", "cpu"], "fp16 needs a CUDA device"),
        (["--steps", "10", "--warmup-steps", "10"], "--warmup-steps"),
        (["--select-split", "nope"], "no selection split 'nope'"),
        (["--select-split", "mini_val"], "also the report split"),
        (["--select-split", "mini_train"], "also the train split"),
        (["--fraction", "0.25"], "fewer than one batch"),
        (["--early-stopping-patience", "5", "--select-split", "none"], "needs a selection"),
    ],
)
def test_bad_training_input_exits_2_with_one_line_and_writes_nothing(
    args: list[str],
    message: str,
    shards: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from trajbench import cli

    out = tmp_path / "run"
    base = ["trajbench", "train", "--shards", str(shards), "--out", str(out), "--batch-size", "8"]
    monkeypatch.setattr(sys, "argv", [*base, "--threads", "1", "--quiet", *args])
    with pytest.raises(SystemExit) as exit_info:
        cli.app()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_overlapping_selection_split_by_sample_ids_or_scenes(tmp_path: Path) -> None:
    # the same scene names in the selection and the report split (only train is prefixed)
    shared_scenes = write_split_folder(tmp_path / "scenes", SPLITS, {"mini_train": "tr-"}, False)
    with pytest.raises(ConfigError, match="shares .* scenes with the report split"):
        train(_config(shared_scenes, tmp_path / "a"), progress=False)
    # a selection split whose samples are the report split's (a copy)
    copied = write_split_folder(tmp_path / "ids", SPLITS, PREFIX, with_maps=False)
    rows = [make_sample("mini_val", i, 3, POINTS) for i in range(8)]
    for row in rows:
        row["scene_name"] = "rep-" + str(row["scene_name"])
    schema.write_shard(rows, copied / "train_val" / "shard-00000.parquet", POINTS)
    with pytest.raises(ConfigError, match="overlaps the report split .* shared sample ids"):
        train(_config(copied, tmp_path / "b"), progress=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


# ----------------------------------------------------------------------- device, precision


def test_device_auto_resolves_to_cpu_here() -> None:
    assert not torch.cuda.is_available()  # this machine; the GPU path is measured elsewhere
    assert resolve_device("auto") == torch.device("cpu")
    assert TrainingOptions().device == "auto"
    with pytest.raises(ConfigError, match="no CUDA device"):
        resolve_device("cuda:0")
    with pytest.raises(ConfigError, match="--device"):
        TrainingOptions(device="tpu").validate()


BF16_TOLERANCE = 0.05  # relative difference of the selection minADE_5 after 4 steps


def test_bf16_autocast_on_cpu_is_close_to_fp32(shards: Path, tmp_path: Path) -> None:
    """bf16 autocast (forward + loss) vs fp32, same seed, 4 steps: the selection
    minADE_5 agrees within 5 % (bf16 has an 8-bit mantissa: ~0.4 % per op)."""
    fp32 = train(_config(shards, tmp_path / "fp32", eval_every=4), progress=False)
    bf16 = train(_config(shards, tmp_path / "bf16", eval_every=4, precision="bf16"), progress=False)
    a = json.loads((fp32 / "metrics.json").read_text())["evaluations"][-1]
    b = json.loads((bf16 / "metrics.json").read_text())["evaluations"][-1]
    assert b["select"]["minADE_5"] == pytest.approx(a["select"]["minADE_5"], rel=BF16_TOLERANCE)
    assert b["train"]["total"] == pytest.approx(a["train"]["total"], rel=BF16_TOLERANCE)
    assert a["select"] != b["select"]  # bf16 did run: the numbers are not bit-identical
    record = json.loads((bf16 / "config.json").read_text())
    assert record["training"]["precision"] == "bf16"


# ----------------------------------------------------------------------- CLI


def test_every_training_command_takes_every_training_flag() -> None:
    from trajbench.cli import _app
    from trajbench.cli.commands.options import TRAINING_FLAGS

    flags = [
        "--preset", "--steps", "--batch-size", "--lr", "--weight-decay", "--lr-schedule",
        "--warmup-steps", "--grad-clip", "--decay-exclusions", "--eval-every",
        "--early-stopping-patience", "--backbone", "--backbone-path", "--device",
        "--precision", "--threads", "--compile", "--max-agents", "--max-lanes", "--train-split",
        "--select-split", "--report-split", "--model-option",
    ]  # fmt: skip
    assert len(flags) == len(TRAINING_FLAGS)
    for command in ("train", "ablate", "fewshot", "regress", "demo"):
        result = CliRunner().invoke(_app, [command, "--help"], env={"COLUMNS": "200"})
        assert result.exit_code == 0, result.output
        missing = [f for f in flags if f not in result.output]
        assert not missing, (command, missing)


def test_options_from_cli_puts_given_flags_over_a_base() -> None:
    from trajbench.cli.commands.options import options_from_cli

    base = TrainingOptions(steps=320, batch_size=8, threads=2)
    merged = options_from_cli(base, steps=100, lr=None, decay_exclusions=False)
    assert (merged.steps, merged.batch_size, merged.threads) == (100, 8, 2)
    assert merged.decay_exclusions is False and merged.lr is None
    assert options_from_cli().preset == "tiny"
    with pytest.raises(ConfigError, match="--steps"):
        options_from_cli(base, steps=0)


def test_presets_and_round_trip() -> None:
    from trajllm.presets import PRESETS

    assert set(PRESETS) == {"tiny", "small", "paper"}
    paper = PRESETS["paper"].training
    assert (paper.batch_size, paper.lr, paper.steps) == (132, 1e-3, 50 * math.ceil(32186 / 132))
    options = TrainingOptions(steps=7, precision="bf16", select_split="none")
    assert TrainingOptions.from_dict(options.to_dict()) == options
    config = RunConfig("s", "o", k=10, training=options)
    assert RunConfig.from_dict(config.to_dict()) == config
    flat = RunConfig.from_dict({"shards": "s", "out": "o", "k": 10, "steps": 7,
                                "precision": "bf16", "select_split": "none"})  # fmt: skip
    assert flat == config
    with pytest.raises(ConfigError, match="unknown"):
        RunConfig.from_dict({"shards": "s", "out": "o", "val_split": "val"})


def test_split_half_gain_on_hand_made_curves() -> None:
    """Evaluation 0 is best on every sample by 1 m: any half picks it and gains 1 m on the
    other; when the last evaluation is best everywhere, selection picks it and gains 0."""
    import numpy as np

    from trajbench.harness.experiment.selection_record import split_half_gain

    early_best = np.array([[1.0] * 6, [2.0] * 6, [2.0] * 6])
    gains, gains_top1 = split_half_gain(early_best, 2 * early_best, halves=20, seed=0)
    assert gains == pytest.approx([1.0] * 20) and gains_top1 == pytest.approx([2.0] * 20)
    last_best = early_best[::-1].copy()
    assert split_half_gain(last_best, last_best, halves=5, seed=0)[0] == pytest.approx([0.0] * 5)
    # sample 0 prefers evaluation 0 strongly, the others mildly prefer the last evaluation:
    # a half holding sample 0 picks evaluation 0 and loses on the other half
    mixed = np.array([[0.0, 3, 3, 3, 3, 3], [9.0, 2, 2, 2, 2, 2]])
    gains, _ = split_half_gain(mixed, mixed, halves=200, seed=1)
    # A holds sample 0 -> picks evaluation 0 -> B (three others) loses 1 m; else picks last -> 0
    assert set(np.round(gains, 9)) == {-1.0, 0.0}
    with pytest.raises(ValueError):
        split_half_gain(np.zeros((1, 6)), np.zeros((1, 6)), halves=1, seed=0)
