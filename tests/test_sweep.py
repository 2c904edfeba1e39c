"""Ablation and few-shot sweeps end to end, with a fast deterministic stand-in runner
(the real trainer is exercised by a separate small test at the end)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from shard_fixtures import write_shard_folder
from typer.testing import CliRunner

from trajbench.cli.commands.ablate import expand_multi_values
from trajbench.core.errors import ConfigError, TrajbenchError
from trajbench.data import nested_subset
from trajbench.harness import sweep
from trajbench.harness.sweep.model_options import identity_suffix
from trajbench.schema import atomic_write_json
from trajllm.presets import preset_options

VARIANT_SCORE = {"full": 1.0, "no_lora": 1.1, "no_lane": 1.2, "no_llm": 1.3}


class FakeRunner:
    """Writes what the trainer writes (config.json, DONE, metrics_<split>.json) with
    metrics that depend on the spec: better for the full model, more data, bigger K."""

    calls: list[str] = []

    def train(self, spec: sweep.RunSpec, settings: sweep.SweepSettings, run_dir: Path) -> Path:
        FakeRunner.calls.append(spec.name)
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(
            run_dir / "config.json",
            {
                "run": {
                    "fraction": spec.fraction,
                    "seed": spec.seed,
                    "train_split": settings.train_split,
                    "shards": str(settings.shards),
                },
                "converged": spec.variant != "no_lane",
                "model": {"trainable_parameters": 1000 + 10 * len(spec.variant)},
            },
        )
        (run_dir / "DONE").write_text("{}")
        return run_dir

    def evaluate(
        self, run_dir: Path, split: str, checkpoint: str = "best", out_dir: Path | None = None
    ) -> dict[str, Any]:
        """Per-sample values base * w_i (w averages to 1 over the split's samples), so the
        metrics are their means, as trajbench.eval.evaluation writes them. Only the selected
        checkpoint is faked: ``checkpoint`` must be "best" and ``out_dir`` the run's."""
        assert checkpoint == "best" and out_dir in (None, run_dir), (checkpoint, out_dir)
        import pandas as pd

        from trajbench.data import ShardDataset
        from trajbench.eval.evaluation import write_parquet

        spec = _spec_of(run_dir.name)
        shards = json.loads((run_dir / "config.json").read_text())["run"]["shards"]
        ids = [s["sample_id"] for s in ShardDataset(shards, split).samples]
        w = 1.0 + 0.5 * (np.arange(len(ids)) - (len(ids) - 1) / 2) / len(ids)
        base = VARIANT_SCORE.get(spec.variant, 2.0) * (5.0 / spec.k) * (1.0 + 1.0 - spec.fraction)
        base *= 1.0 + 0.01 * spec.seed
        columns: dict[str, Any] = {"location": ["fixture-town"] * len(ids)}
        for k, scale in ((1, 1.5), (spec.k, 1.0)):
            b = base * scale
            columns.update(
                {
                    f"minADE_{k}": b * w,
                    f"minFDE_{k}": 2 * b * w,
                    f"MR_endpoint_{k}": np.minimum(1.0, b * w / 4),
                    f"MR_nuscenes_{k}": np.minimum(1.0, b * w / 3),
                    f"brier_minFDE_{k}": 2 * b * w + 0.5,
                }
            )
        columns["gt_offroad"] = (np.arange(len(ids)) % 4 == 0).astype(float)
        frame = pd.DataFrame(columns, index=pd.Index(ids, name="sample_id"))
        write_parquet(frame, run_dir / f"per_sample_{split}.parquet")
        skip = ("location", "gt_offroad")
        metrics = {key: float(frame[key].mean()) for key in columns if key not in skip}
        result = {"split": split, "metrics": metrics, "offroad_rate": 0.1 * base}
        atomic_write_json(run_dir / f"metrics_{split}.json", result)
        return result


# the run-name suffix of tiny's own options (mode prior + trajectory anchor), which every
# Traj-LLM run of the preset as it is carries (trajllm.config.identity_options)
TINY = identity_suffix(preset_options("tiny"))


def _spec_of(name: str) -> sweep.RunSpec:
    """The spec a run folder's name was made from; a Traj-LLM name ends in ``-mo<hash>``
    for the options in effect (tiny's own included), which is not part of the spec."""
    parts = [part for part in name.split("-") if not part.startswith("mo")]
    model, variant, k, fraction, seed, *steps = parts  # "-n<steps>" when set
    return sweep.RunSpec(
        model,
        variant,
        int(k[1:]),
        float(fraction[1:]),
        int(seed[1:]),
        int(steps[0][1:]) if steps else None,
    )


class FakeBaseline:
    def __init__(self, name: str, oracle: bool, error: float) -> None:
        self.name, self.oracle, self.error = name, oracle, error

    def predict(self, batch: Any, num_modes: int) -> Any:
        import torch

        from trajbench.interface import Prediction

        trajectories = batch.future[:, None].repeat(1, num_modes, 1, 1) + self.error
        probabilities = torch.full((batch.size, num_modes), 1.0 / num_modes)
        return Prediction(trajectories=trajectories, probabilities=probabilities)


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_shard_folder(
        tmp_path_factory.mktemp("data") / "shards", {"mini_train": 20, "mini_val": 8}
    )


@pytest.fixture
def fake_baselines(monkeypatch: pytest.MonkeyPatch) -> None:
    from trajbench import baselines

    registry = {
        "cv": FakeBaseline("constant velocity", False, 3.0),
        "oracle": FakeBaseline("physics oracle", True, 0.0),
    }
    monkeypatch.setattr(baselines, "get_baseline", registry.__getitem__)
    monkeypatch.setattr(baselines, "BASELINES", registry)


def _settings(shards: Path, out: Path, **kw: Any) -> sweep.SweepSettings:
    """Sweep settings; keywords that name a TrainingOptions field go into ``training``
    (batch 4 unless given, so that a 25 % subset of the 20 training samples fits)."""
    from trajbench.harness.options import TRAINING_OPTION_NAMES, TrainingOptions

    training: dict[str, Any] = {"batch_size": 4}
    training.update({k: kw.pop(k) for k in list(kw) if k in TRAINING_OPTION_NAMES})
    values: dict[str, Any] = dict(shards=shards, out=out, ks=(5,), seeds=(0,), progress=False)
    values.update(kw)
    return sweep.SweepSettings(**values, training=TrainingOptions(**training))


def test_ablation_writes_every_format_and_reuses_finished_runs(
    shards: Path, tmp_path: Path, fake_baselines: None
) -> None:
    FakeRunner.calls = []
    config = sweep.AblationConfig(
        _settings(shards, tmp_path, seeds=(0, 1)), baselines=("cv", "oracle"), learned_baselines=()
    )
    outcome = sweep.run_ablation(config, runner=FakeRunner())
    assert len(FakeRunner.calls) == 8  # 4 variants x 2 seeds
    paths = outcome.tables["ablation_k5"]
    assert sorted(paths) == ["csv", "json", "md", "provenance", "tex"]
    data = json.loads(paths["json"].read_text())
    rows = {r["model"]: r for r in data["rows"]}
    full = rows["Traj-LLM"]
    assert full["llm"] and full["lora"] and full["lane"]
    assert not rows["w/o LLM"]["llm"] and rows["w/o LLM"]["lane"]
    assert rows["w/o Lane"]["lane"] is False and rows["w/o LoRA"]["lora"] is False
    # mean and sample std over the two seeds (1.00 and 1.01)
    assert full["minADE_5"]["mean"] == pytest.approx(1.005)
    assert full["minADE_5"]["std"] == pytest.approx(math.sqrt(2 * 0.005**2))
    assert full["minADE_1"]["mean"] == pytest.approx(1.5 * 1.005)  # K=1 beside K
    assert full["paper_minADE"] == 1.24 and rows["w/o LLM"]["paper_MR_endpoint"] == 0.47
    assert full["paper_params"] == 7_720_000
    assert full["params"] == 1040  # as the run recorded it
    # the oracle is shown, not ranked; the full model is best among the rest
    oracle_index = [
        i for i, r in enumerate(data["rows"]) if r["model"].startswith("physics oracle")
    ][0]
    assert data["rows"][oracle_index]["ranked"] is False
    best = [i for i, m in data["highlights"]["minADE_5"].items() if m == "best"]
    assert [data["rows"][int(i)]["model"] for i in best] == ["Traj-LLM"]
    assert data["provenance"]["data_source"] == "fixture"
    assert data["provenance"]["seeds"] == [0, 1]
    assert "mini_val (8 samples)" in data["provenance"]["extra"]["reported split"]
    tex = paths["tex"].read_text()
    assert r"\textbf{1.005}" in tex and r"\toprule" in tex and r"\bottomrule" in tex
    assert paths["md"].read_text().rstrip().endswith("ablation_k5.provenance.json")
    sidecar = "\n".join(json.loads(paths["provenance"].read_text())["provenance_lines"])
    assert "data source: fixture" in sidecar and "commit:" in sidecar and "date:" in sidecar
    assert (tmp_path / "ablation_runs.json").is_file() and (
        tmp_path / "ablation_runs.csv"
    ).is_file()

    # A second sweep reuses every finished run (DONE present) and trains nothing.
    FakeRunner.calls = []
    again = sweep.run_ablation(config, runner=FakeRunner())
    assert FakeRunner.calls == [] and all(r.reused for r in again.runs)
    # An interrupted run (no DONE) is trained again, the others are not.
    (Path(again.runs[0].run_dir) / "DONE").unlink()
    sweep.run_ablation(config, runner=FakeRunner())
    assert FakeRunner.calls == [again.runs[0].spec.name]


def test_ablation_rows_carry_k1_intervals_convergence_and_selection(
    shards: Path, tmp_path: Path, fake_baselines: None
) -> None:
    config = sweep.AblationConfig(
        _settings(shards, tmp_path, seeds=(0, 1, 2)),
        baselines=("cv",),
        learned_baselines=(),
        bootstrap=200,
        bootstrap_seed=5,
    )
    outcome = sweep.run_ablation(config, runner=FakeRunner())
    paths = outcome.tables["ablation_k5"]
    data = json.loads(paths["json"].read_text())
    keys = [c["key"] for c in data["columns"]]
    for kk in (1, 5):  # K=1 beside K, both miss rates under their own names
        for m in ("minADE", "minFDE", "MR_nuscenes", "MR_endpoint"):
            assert f"{m}_{kk}" in keys
    assert "MR" not in keys and "delta_minADE_5" in keys and "delta_minFDE_5" in keys
    headers = [c["header"] for c in data["columns"]]
    assert "MR_1 (nuScenes)" in headers and "MR_5 (endpoint)" in headers
    rows = {r["model"]: r for r in data["rows"]}
    assert rows["Traj-LLM"]["delta_minADE_5"] is None  # the reference itself
    # w/o LLM is 1.3x the full model on every sample: a difference of 0.3 * the full
    # model's mean, and the interval excludes zero
    no_llm = rows["w/o LLM"]["delta_minADE_5"]
    full_mean = rows["Traj-LLM"]["minADE_5"]["mean"]
    assert no_llm["estimate"] == pytest.approx(0.3 * full_mean)
    assert no_llm["low"] < no_llm["estimate"] < no_llm["high"] and no_llm["excludes_zero"]
    assert no_llm["resamples"] == 200 and no_llm["seeds"] == 3 and no_llm["samples"] == 8
    # the baseline's one row is paired with every seed of the full model
    cv = rows["constant velocity (baseline)"]["delta_minADE_5"]
    assert cv["seeds"] == 3 and cv["low"] <= cv["estimate"] <= cv["high"]
    # convergence as the runs recorded it; unconverged runs are flagged
    assert rows["w/o Lane"]["converged"] == "no" and rows["Traj-LLM"]["converged"] == "yes"
    assert rows["constant velocity (baseline)"]["converged"] is None
    md, tex, csv_text = (paths[f].read_text() for f in ("md", "tex", "csv"))
    assert "†" in md and "excludes zero" in md and r"$^\dagger$" in tex
    assert (
        "delta_minADE_5_low"
        in csv_text.splitlines()[
            next(i for i, line in enumerate(csv_text.splitlines()) if not line.startswith("#"))
        ]
    )
    # which split chose the checkpoint (the stand-in records none: said so) and which is reported
    selection = data["provenance"]["extra"]["checkpoint selection"]
    assert "not recorded" in selection and selection.endswith("reported on mini_val")
    assert "last checkpoint" not in selection
    # off-road beside its floor: the ground truth's own rate (2 of the 8 samples here)
    assert "Off-road" in headers and rows["Traj-LLM"]["offroad_rate"]["mean"] > 0
    assert rows["constant velocity (baseline)"]["offroad_rate"] is not None  # same maps
    assert any("0.250 overall" in n and "fixture-town 0.250" in n for n in data["notes"])
    runs = json.loads((tmp_path / "ablation_runs.json").read_text())
    assert {"converged", "selection_split", "minADE_1", "MR_endpoint_5"} <= set(runs[0])


def test_without_the_full_model_there_are_no_differences(shards: Path, tmp_path: Path) -> None:
    config = sweep.AblationConfig(
        _settings(shards, tmp_path), variants=("no_llm",), baselines=(), learned_baselines=()
    )
    data = json.loads(
        sweep.run_ablation(config, runner=FakeRunner()).tables["ablation_k5"]["json"].read_text()
    )
    assert not [c for c in data["columns"] if c["key"].startswith("delta_")]
    assert any("No Δ columns" in n for n in data["notes"])


def test_bootstrap_count_below_100_fails_before_training(shards: Path, tmp_path: Path) -> None:
    FakeRunner.calls = []
    with pytest.raises(ConfigError, match="bootstrap count must be >= 100"):
        sweep.run_ablation(
            sweep.AblationConfig(_settings(shards, tmp_path), bootstrap=99), runner=FakeRunner()
        )
    with pytest.raises(ConfigError, match="bootstrap count must be >= 100"):
        sweep.run_fewshot(
            sweep.FewshotConfig(_settings(shards, tmp_path), bootstrap=10), runner=FakeRunner()
        )
    assert FakeRunner.calls == [] and not (tmp_path / "runs").exists()


def test_baselines_get_the_sweeps_caps_and_the_cache_key_holds_them(
    shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from trajbench import baselines

    seen: list[tuple[int, int]] = []

    class Recording(FakeBaseline):
        def predict(self, batch: Any, num_modes: int) -> Any:
            seen.append((int(batch.agent_history.shape[1]), int(batch.lane_points.shape[1])))
            return super().predict(batch, num_modes)

    registry = {"cv": Recording("constant velocity", False, 3.0)}
    monkeypatch.setattr(baselines, "get_baseline", registry.__getitem__)
    monkeypatch.setattr(baselines, "BASELINES", registry)
    settings = _settings(shards, tmp_path, max_agents=2, max_lanes=3)
    settings, _, split = sweep._prepare(settings)
    first = sweep.evaluate_baselines(("cv",), settings, split=split)
    assert seen and all(a <= 2 and lanes <= 3 for a, lanes in seen)
    cached = json.loads((tmp_path / "baselines" / split / "cv-k5.json").read_text())
    assert cached["caps"] == {"max_agents": 2, "max_lanes": 3} and "agents=2" in cached["data"]
    assert (tmp_path / "baselines" / split / "cv-k5.per_sample.parquet").is_file()
    seen.clear()
    again = sweep.evaluate_baselines(("cv",), settings, split=split)
    assert seen == [] and again[0].metrics == first[0].metrics  # same caps: cached
    wider, _, _ = sweep._prepare(_settings(shards, tmp_path, max_agents=32, max_lanes=128))
    sweep.evaluate_baselines(("cv",), wider, split=split)
    assert seen and max(lanes for _, lanes in seen) > 3  # other caps: evaluated again


def test_changed_settings_do_not_reuse_runs(shards: Path, tmp_path: Path) -> None:
    FakeRunner.calls = []
    for steps in (1, 2):
        config = sweep.AblationConfig(
            _settings(shards, tmp_path, steps=steps),
            variants=("full",),
            baselines=(),
            learned_baselines=(),
        )
        sweep.run_ablation(config, runner=FakeRunner())
    assert len(FakeRunner.calls) == 2


def test_parallel_jobs_give_the_same_table(shards: Path, tmp_path: Path) -> None:
    tables = []
    for jobs in (1, 2):
        config = sweep.AblationConfig(
            _settings(shards, tmp_path / f"j{jobs}", jobs=jobs),
            variants=("full", "no_llm"),
            baselines=(),
            learned_baselines=(),
        )
        outcome = sweep.run_ablation(config, runner=FakeRunner())
        tables.append(json.loads(outcome.tables["ablation_k5"]["json"].read_text())["rows"])
    assert tables[0] == tables[1]


class FailingRunner(FakeRunner):
    def train(self, spec: sweep.RunSpec, settings: sweep.SweepSettings, run_dir: Path) -> Path:
        if spec.variant == "no_lane":
            raise TrajbenchError("planted failure")
        return super().train(spec, settings, run_dir)


def test_a_failed_run_is_reported_and_the_others_are_kept(shards: Path, tmp_path: Path) -> None:
    config = sweep.AblationConfig(_settings(shards, tmp_path), baselines=(), learned_baselines=())
    with pytest.raises(TrajbenchError, match=r"(?s)1 of 4 runs failed.*no_lane.*planted failure"):
        sweep.run_ablation(config, runner=FailingRunner())
    done = sorted(p.parent.name for p in tmp_path.glob("runs/*/*/DONE"))
    assert done == [f"trajllm-{v}-k5-f1-s0{TINY}" for v in ("full", "no_llm", "no_lora")]


def test_fewshot_tables_curves_and_nested_subsets(
    shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from trajbench import report

    figures: dict[int, dict[str, Any]] = {}
    original = report.fewshot_figure

    def spy(k: int, points: Any, *args: Any, **kwargs: Any) -> Any:
        figures[k] = {"points": list(points), **kwargs}
        return original(k, points, *args, **kwargs)

    monkeypatch.setattr(report, "fewshot_figure", spy)
    FakeRunner.calls = []
    config = sweep.FewshotConfig(_settings(shards, tmp_path, ks=(5, 10)), ratios=(0.25, 0.5))
    outcome = sweep.run_fewshot(config, runner=FakeRunner())
    # 2 ratios + the 100 % reference, for each K
    assert sorted(FakeRunner.calls) == sorted(
        f"trajllm-full-k{k}-f{f:g}-s0" for k in (5, 10) for f in (0.25, 0.5, 1.0)
    )
    for k in (5, 10):
        data = json.loads(outcome.tables[f"fewshot_k{k}"]["json"].read_text())
        labels = [r["ratio"] for r in data["rows"]]
        assert labels == ["25%", "50%", "100% (full data, reference)"]
        assert [r["train_samples"] for r in data["rows"]] == [5, 10, 20]
        assert data["rows"][2]["ranked"] is False
        assert data["rows"][1]["paper_minADE"] == {5: 1.30, 10: 1.02}[k]
        assert data["rows"][2]["paper_minADE"] == {5: 1.24, 10: 0.99}[k]  # Table I/II
        assert (tmp_path / "figures" / f"fewshot_k{k}.png").stat().st_size > 1000
        band = data["rows"][0][f"ci_minADE_{k}"]
        mean = data["rows"][0][f"minADE_{k}"]["mean"]
        assert band["low"] < mean < band["high"] and band["estimate"] == pytest.approx(mean)
        assert "minADE_1" in data["rows"][0] and data["rows"][0]["converged"] == "yes"
        assert (tmp_path / "figures" / f"fewshot_k{k}.svg").read_text().lstrip().startswith("<?xml")
        # the curve gets a band per metric and the constant-velocity reference line
        drawn = figures[k]
        assert all(set(p.bands) == {"minADE", "minFDE", "MR_endpoint"} for p in drawn["points"])
        assert drawn["points"][0].bands["minADE"].low < drawn["points"][0].values["minADE"].mean
        assert drawn["reference"] and drawn["reference"]["minADE"] > 0
        assert drawn["reference_label"].startswith("constant velocity")
    # the subsets the trainer draws for one seed are nested
    small, large = nested_subset(20, 0.25, 0), nested_subset(20, 0.5, 0)
    assert set(small) < set(large) and len(small) == 5


@pytest.mark.parametrize(
    "text, step, expected",
    [
        ("0.1..0.5", None, (0.1, 0.2, 0.3, 0.4, 0.5)),
        ("0.1..0.5", 0.2, (0.1, 0.3, 0.5)),
        ("0.2..0.2", None, (0.2,)),
        ("0.1,0.25,0.5", None, (0.1, 0.25, 0.5)),
        ("1", None, (1.0,)),
    ],
)
def test_parse_ratios(text: str, step: float | None, expected: tuple[float, ...]) -> None:
    assert sweep.parse_ratios(text, step) == pytest.approx(expected)


@pytest.mark.parametrize(
    "text, step, message",
    [
        ("0..0.5", None, "outside"),
        ("0.1..1.5", None, "outside"),
        ("-0.1,0.2", None, "outside"),
        ("0.5..0.1", None, "empty range"),
        ("0.1..0.5", 0.0, "step must be > 0"),
        ("0.1..", None, "malformed"),
        ("a,b", None, "not a number"),
        ("0.1,,0.2", None, "empty item"),
        ("0.1,0.1", None, "duplicate"),
        ("", None, "empty"),
        ("0.1,0.2", 0.1, "only applies to a range"),
    ],
)
def test_bad_ratios_are_config_errors(text: str, step: float | None, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        sweep.parse_ratios(text, step)


def test_cli_rejects_bad_ratios_with_a_nonzero_exit(shards: Path, tmp_path: Path) -> None:
    from trajbench.cli import _app

    result = CliRunner().invoke(
        _app,
        [
            "fewshot",
            "--shards",
            str(shards),
            "--out",
            str(tmp_path),
            "--ratios",
            "0.5..0.1",
            "--k",
            "5",
        ],
    )
    assert result.exit_code != 0
    assert isinstance(result.exception, ConfigError) and "empty range" in str(result.exception)


def test_cli_exit_code_2_for_bad_ratios(
    shards: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from trajbench import cli

    monkeypatch.setattr(
        sys,
        "argv",
        [
            "trajbench",
            "fewshot",
            "--shards",
            str(shards),
            "--out",
            str(tmp_path),
            "--ratios",
            "0,0.5",
        ],
    )
    with pytest.raises(SystemExit) as exit_info:
        cli.app()
    assert exit_info.value.code == 2
    assert "outside (0, 1]" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["ablate", "fewshot"])
def test_unknown_report_checkpoint_exits_2_before_any_run(
    command: str,
    shards: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from trajbench import cli

    argv = ["trajbench", command, "--shards", str(shards), "--out", str(tmp_path / "o")]
    monkeypatch.setattr(sys, "argv", [*argv, "--report-checkpoint", "best-ever"])
    with pytest.raises(SystemExit) as exit_info:
        cli.app()
    assert exit_info.value.code == 2
    assert "--report-checkpoint must be one of selected, last" in capsys.readouterr().err
    assert not (tmp_path / "o" / "runs").exists()


def test_multi_value_flags_expand() -> None:
    args = ["--k", "5", "10", "--seeds", "0", "1", "2", "--out", "x", "--lr", "-1e-3"]
    assert expand_multi_values(args, ("--k", "--seeds")) == [
        "--k",
        "5",
        "--k",
        "10",
        "--seeds",
        "0",
        "--seeds",
        "1",
        "--seeds",
        "2",
        "--out",
        "x",
        "--lr",
        "-1e-3",
    ]


def test_cli_ablate_passes_ks_and_seeds(
    shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from trajbench.cli import _app

    seen: dict[str, Any] = {}

    def fake_run(config: sweep.AblationConfig, console: Any = None) -> sweep.SweepOutcome:
        seen["config"] = config
        return sweep.SweepOutcome()

    monkeypatch.setattr(sweep, "run_ablation", fake_run)
    result = CliRunner().invoke(
        _app,
        [
            "ablate",
            "--shards",
            str(shards),
            "--out",
            str(tmp_path),
            "--k",
            "5",
            "10",
            "--seeds",
            "0",
            "1",
            "2",
            "--jobs",
            "2",
            "--steps",
            "1",
            "--backbone",
            "minilm",
            "--weight-decay",
            "0.05",
            "--lr-schedule",
            "cosine",
            "--grad-clip",
            "0",
            "--no-decay-exclusions",
            "--threads",
            "1",
            "--precision",
            "bf16",
            "--select-split",
            "none",
            "--no-lstm",
        ],
    )
    assert result.exit_code == 0, result.output
    settings = seen["config"].settings
    assert settings.ks == (5, 10) and settings.seeds == (0, 1, 2) and settings.jobs == 2
    assert settings.steps == 1 and settings.backbone == "minilm"
    training = settings.training
    assert (training.weight_decay, training.lr_schedule, training.grad_clip) == (0.05, "cosine", 0)
    assert training.decay_exclusions is False and training.threads == 1
    assert training.precision == "bf16" and training.select_split == "none"
    assert seen["config"].learned_baselines == ()
    # without --seeds, ablate runs three seeds
    result = CliRunner().invoke(
        _app, ["ablate", "--shards", str(shards), "--out", str(tmp_path), "--no-lstm"]
    )
    assert result.exit_code == 0, result.output
    assert seen["config"].settings.seeds == (0, 1, 2)


def test_lstm_cv_is_opt_in_and_gets_its_own_row(
    shards: Path, tmp_path: Path, fake_baselines: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The ablation trains the plain LSTM by default; ``--lstm-cv`` adds the anchored one,
    which gets its own run folder (no model-option suffix) and its own labelled row."""
    from trajbench.cli import _app

    assert sweep.AblationConfig(_settings(shards, tmp_path)).learned_baselines == ("lstm",)
    FakeRunner.calls = []
    config = sweep.AblationConfig(
        _settings(shards, tmp_path, seeds=(0,)),
        variants=("full",),
        baselines=("cv",),
        learned_baselines=("lstm", "lstm_cv"),
    )
    outcome = sweep.run_ablation(config, runner=FakeRunner())
    assert sorted(FakeRunner.calls) == sorted(
        ["trajllm-full-k5-f1-s0", "lstm-full-k5-f1-s0", "lstm_cv-full-k5-f1-s0"]
    )
    data = json.loads(outcome.tables["ablation_k5"]["json"].read_text())
    models = [r["model"] for r in data["rows"]]
    assert "LSTM (baseline, learned)" in models
    assert "LSTM + CV anchor (baseline, learned)" in models
    seen: dict[str, Any] = {}

    def fake_run(config: sweep.AblationConfig, console: Any = None) -> sweep.SweepOutcome:
        seen["config"] = config
        return sweep.SweepOutcome()

    monkeypatch.setattr(sweep, "run_ablation", fake_run)
    place = ["ablate", "--shards", str(shards), "--out", str(tmp_path)]
    for flags, expected in (
        ([], ("lstm",)),
        (["--lstm-cv"], ("lstm", "lstm_cv")),
        (["--lstm-cv", "--no-lstm"], ("lstm_cv",)),
    ):
        result = CliRunner().invoke(_app, [*place, *flags])
        assert result.exit_code == 0, result.output
        assert seen["config"].learned_baselines == expected


def test_demo_orchestration_with_a_stand_in_trainer(tmp_path: Path) -> None:
    """synth -> convert -> ablation -> few-shot -> summary (runs faked; data, baselines,
    tables and curves real); a rerun reuses the data and every run."""
    FakeRunner.calls = []
    config = sweep.DemoConfig(out=tmp_path, ks=(5,), jobs=1, plots=0, progress=False)
    outcome = sweep.run_demo(config, runner=FakeRunner())
    assert (tmp_path / "data" / "shards" / "manifest.json").is_file()
    # 4 variants + LSTM at 100 %, then 2 few-shot ratios (100 % reused from the ablation)
    assert len(FakeRunner.calls) == 7
    assert sorted(outcome.ablation.tables) == ["ablation_k5"]
    assert sorted(outcome.fewshot.tables) == ["fewshot_k5"]
    data = json.loads(outcome.ablation.tables["ablation_k5"]["json"].read_text())
    assert data["provenance"]["data_source"] == "synthetic"
    assert any(r["model"].startswith("constant velocity") for r in data["rows"])
    assert "tables/fewshot_k5.tex" in outcome.summary.read_text()
    FakeRunner.calls = []
    sweep.run_demo(config, runner=FakeRunner())
    assert FakeRunner.calls == []


@pytest.mark.slow
def test_ablate_and_fewshot_cli_with_the_real_trainer(tmp_path: Path) -> None:
    """The real thing, as small as it gets: tiny preset, 2 steps of batch 4, one seed,
    K=5. Every few-shot ratio trains the same number of optimizer steps."""
    from trajbench.cli import _app

    data = write_shard_folder(tmp_path / "shards", {"mini_train": 8, "mini_val": 4})
    out = tmp_path / "results"
    common = [
        "--shards",
        str(data),
        "--out",
        str(out),
        "--k",
        "5",
        "--seeds",
        "0",
        "--steps",
        "2",
        "--batch-size",
        "4",
        "--max-agents",
        "4",
        "--max-lanes",
        "16",
        "--no-progress",
    ]
    result = CliRunner().invoke(_app, ["ablate", *common, "--baselines", "constant_velocity"])
    assert result.exit_code == 0, result.output
    table = json.loads((out / "tables" / "ablation_k5.json").read_text())
    models = [r["model"] for r in table["rows"]]
    assert models[:4] == ["w/o LLM", "w/o LoRA", "w/o Lane", "Traj-LLM"]
    assert "LSTM (baseline, learned)" in models and "constant velocity (baseline)" in models
    full = table["rows"][3]
    assert full["minADE_5"]["n"] == 1 and full["minADE_5"]["mean"] > 0 and full["params"] > 0
    # the real evaluation writes per-sample metrics, so every other row has its interval
    for row in table["rows"][:3] + table["rows"][4:]:
        assert row["delta_minADE_5"]["low"] <= row["delta_minADE_5"]["high"], row["model"]
    assert table["rows"][0]["params"] < full["params"]  # w/o LLM has no LoRA adapters
    for fmt in ("md", "csv", "json", "tex"):
        assert (out / "tables" / f"ablation_k5.{fmt}").stat().st_size > 0
    assert len(list(out.glob("runs/*/*/DONE"))) == 5

    result = CliRunner().invoke(_app, ["fewshot", *common, "--ratios", "0.5"])
    assert result.exit_code == 0, result.output
    assert "(1 reused from earlier)" in result.output  # the 100 % run of the ablation
    fewshot = json.loads((out / "tables" / "fewshot_k5.json").read_text())
    assert [r["train_samples"] for r in fewshot["rows"]] == [4, 8]
    half = next(out.glob(f"runs/*/trajllm-full-k5-f0.5-s0{TINY}/config.json"))
    assert json.loads(half.read_text())["data"]["train_samples_used"] == 4  # as the trainer drew it
    # equal budgets: the 50 % run made as many optimizer steps as the full-data run
    full_run = next(out.glob(f"runs/*/trajllm-full-k5-f1-s0{TINY}"))
    done = [json.loads((d / "DONE").read_text()) for d in (half.parent, full_run)]
    assert [d["final_step"] for d in done] == [2, 2]
    assert json.loads(half.read_text())["training"]["steps_per_epoch"] == 1  # 4 samples, batch 4
    assert json.loads((full_run / "config.json").read_text())["training"]["steps_per_epoch"] == 2
    for name in ("fewshot_k5.md", "fewshot_k5.csv", "fewshot_k5.tex"):
        assert (out / "tables" / name).is_file()
    assert (out / "figures" / "fewshot_k5.png").is_file() and (
        out / "figures" / "fewshot_k5.svg"
    ).is_file()

    # The same runs reported at their last checkpoint: nothing is trained again, each run's
    # last.pt is evaluated into RUN/eval-last (its selected evaluation stays as it was),
    # and the tables and the runs file say which checkpoint they report.
    selected_before = {p: p.read_bytes() for p in out.glob("runs/*/*/metrics_mini_val.json")}
    result = CliRunner().invoke(
        _app, ["ablate", *common, "--baselines", "constant_velocity", "--report-checkpoint", "last"]
    )
    assert result.exit_code == 0, result.output
    assert len(list(out.glob("runs/*/*/DONE"))) == 6  # no new run (5 ablation + 1 few-shot)
    assert {p: p.read_bytes() for p in out.glob("runs/*/*/metrics_mini_val.json")} == (
        selected_before
    )
    for run_dir in out.glob("runs/*/*-k5-f1-s0"):
        last = json.loads((run_dir / "eval-last" / "metrics_mini_val.json").read_text())
        assert last["provenance"]["checkpoint"] == "last"
        assert last["provenance"]["checkpoint_step"] == 2
        assert (run_dir / "eval-last" / "per_sample_mini_val.parquet").is_file()
    runs = json.loads((out / "ablation_runs.json").read_text())
    learned = [r for r in runs if r.get("run_dir")]
    assert learned and all(r["checkpoint"] == "last" for r in learned)
    assert all(r["selection_split"] is None for r in learned)
    table = json.loads((out / "tables" / "ablation_k5.json").read_text())
    assert table["provenance"]["extra"]["checkpoint selection"].startswith("last checkpoint")
    full_row = next(r for r in table["rows"] if r["model"] == "Traj-LLM")
    full_last = json.loads(
        (
            next(out.glob(f"runs/*/trajllm-full-k5-f1-s0{TINY}"))
            / "eval-last"
            / "metrics_mini_val.json"
        ).read_text()
    )
    assert full_row["minADE_5"]["mean"] == pytest.approx(full_last["metrics"]["minADE_5"])


def test_fewshot_step_budgets_equal_and_proportional(shards: Path, tmp_path: Path) -> None:
    """Equal (default): every ratio's run gets the sweep's budget (RunSpec.steps None, the
    runner trains settings.steps); proportional: steps x ratio, in the run's name."""
    seen: dict[str, int] = {}

    class Recording(FakeRunner):
        def train(self, spec: sweep.RunSpec, settings: sweep.SweepSettings, run_dir: Path) -> Path:
            seen[spec.name] = spec.steps if spec.steps is not None else settings.steps
            return super().train(spec, settings, run_dir)

    settings = _settings(shards, tmp_path / "equal", steps=40)
    sweep.run_fewshot(sweep.FewshotConfig(settings, ratios=(0.25, 0.5)), runner=Recording())
    assert sorted(seen.values()) == [40, 40, 40]
    seen.clear()
    settings = _settings(shards, tmp_path / "prop", steps=40)
    config = sweep.FewshotConfig(settings, ratios=(0.25, 0.5), budget="proportional")
    sweep.run_fewshot(config, runner=Recording())
    assert seen == {
        "trajllm-full-k5-f0.25-s0-n10": 10,
        "trajllm-full-k5-f0.5-s0-n20": 20,
        "trajllm-full-k5-f1-s0": 40,
    }


def test_sweep_bad_input_fails_before_any_run(shards: Path, tmp_path: Path) -> None:
    FakeRunner.calls = []
    with pytest.raises(ConfigError, match="ratio 0.1 of mini_train is 2 samples, fewer than one"):
        sweep.run_fewshot(
            sweep.FewshotConfig(_settings(shards, tmp_path), ratios=(0.1, 0.5)),
            runner=FakeRunner(),
        )
    with pytest.raises(ConfigError, match="--steps must be an integer >= 1"):
        sweep.run_ablation(
            sweep.AblationConfig(_settings(shards, tmp_path, steps=0)), runner=FakeRunner()
        )
    with pytest.raises(ConfigError, match="no selection split 'train_val'"):
        sweep.run_ablation(
            sweep.AblationConfig(_settings(shards, tmp_path, select_split="train_val")),
            runner=FakeRunner(),
        )
    with pytest.raises(ConfigError, match="also the report split"):
        sweep.run_ablation(
            sweep.AblationConfig(_settings(shards, tmp_path, select_split="mini_val")),
            runner=FakeRunner(),
        )
    assert FakeRunner.calls == [] and not (tmp_path / "runs").exists()


def test_fingerprint_covers_every_learning_option(shards: Path, tmp_path: Path) -> None:
    base = _settings(shards, tmp_path).fingerprint()
    changed = {
        "steps": 7, "batch_size": 2, "lr": 0.01, "weight_decay": 0.5, "lr_schedule": "constant",
        "warmup_steps": 3, "grad_clip": 0.0, "decay_exclusions": False, "eval_every": 2,
        "early_stopping_patience": 4, "backbone": "gpt2", "precision": "bf16",
        "max_agents": 4, "max_lanes": 8, "train_split": "x", "select_split": "y",
    }  # fmt: skip
    for name, value in changed.items():
        assert _settings(shards, tmp_path, **{name: value}).fingerprint() != base, name
    for name, value in {"device": "cpu", "threads": 1, "report_split": "z"}.items():
        assert _settings(shards, tmp_path, **{name: value}).fingerprint() == base, name
    # the preset's default budget, written out, is the same setting
    steps = _settings(shards, tmp_path).steps
    assert _settings(shards, tmp_path, steps=steps).fingerprint() == base


def test_bad_names_fail_before_any_run(shards: Path, tmp_path: Path) -> None:
    FakeRunner.calls = []
    with pytest.raises(ConfigError, match="unknown baselines"):
        sweep.run_ablation(
            sweep.AblationConfig(_settings(shards, tmp_path), baselines=("nope",)),
            runner=FakeRunner(),
        )
    with pytest.raises(ConfigError, match="preset"):
        sweep.run_ablation(
            sweep.AblationConfig(_settings(shards, tmp_path, preset="huge")), runner=FakeRunner()
        )
    with pytest.raises(ConfigError, match="variants"):
        sweep.run_ablation(
            sweep.AblationConfig(_settings(shards, tmp_path), variants=("no_mamba",)),
            runner=FakeRunner(),
        )
    assert FakeRunner.calls == []


def test_runs_are_handed_out_longest_first_by_relative_cost() -> None:
    """The pool gets the LLM variants before w/o LLM and the LSTM; a run with its own
    (few-shot proportional) budget costs in proportion to its steps."""
    from trajbench.harness.sweep.runs import relative_cost

    full = sweep.RunSpec("trajllm", "full", 5, 1.0, 0)
    no_llm = sweep.RunSpec("trajllm", "no_llm", 5, 1.0, 0)
    lstm = sweep.RunSpec("lstm", "full", 5, 1.0, 0)
    short = sweep.RunSpec("trajllm", "full", 5, 0.1, 0, steps=80)
    costs = [relative_cost(spec, 800) for spec in (full, no_llm, lstm, short)]
    assert costs[0] == 800.0
    assert costs[0] > costs[1] > costs[2]
    assert costs[3] == 80.0
