"""``--model-option KEY=VALUE``: parsing by the field's type, refusals, exit code 2 before
any run, the runs' identity (unchanged without options, Traj-LLM only with them), the
tables' provenance line, and the option reaching the built model's config."""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from shard_fixtures import write_shard_folder
from typer.testing import CliRunner

from trajbench.core.errors import ConfigError
from trajbench.harness import sweep
from trajbench.harness.options import TrainingOptions
from trajbench.harness.sweep import model_options as mo
from trajbench.schema import atomic_write_json
from trajllm.presets import preset_options


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_shard_folder(
        tmp_path_factory.mktemp("data") / "shards", {"mini_train": 8, "mini_val": 4}
    )


# ------------------------------------------------------------------------ parsing


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("detach_mode_head=true", {"detach_mode_head": True}),
        ("detach_mode_head=FALSE", {"detach_mode_head": False}),
        ("detach_mode_head=1", {"detach_mode_head": True}),
        ("lane_checkpoint=0", {"lane_checkpoint": False}),
        ("latent_dim=8", {"latent_dim": 8}),
        ("backbone_layers=+3", {"backbone_layers": 3}),
        ("mode_temperature=0.5", {"mode_temperature": 0.5}),
        ("lane_loss_weight=1e-1", {"lane_loss_weight": 0.1}),
        ("lora_alpha=4", {"lora_alpha": 4.0}),  # a float field stores a float
        ("mode_target=soft", {"mode_target": "soft"}),
        ("backbone_dropout=none", {"backbone_dropout": None}),  # float | None
        ("backbone_dropout=None", {"backbone_dropout": None}),
        ("backbone_dropout=0.2", {"backbone_dropout": 0.2}),
        ("backbone_layers=none", {"backbone_layers": None}),  # int | None
    ],
)
def test_values_are_parsed_by_the_fields_type(text: str, expected: dict[str, Any]) -> None:
    parsed = mo.parse_model_options([text])
    assert parsed == expected
    assert [type(v) for v in parsed.values()] == [type(v) for v in expected.values()]


def test_several_options_are_sorted_and_described() -> None:
    parsed = mo.parse_model_options(["mode_target=soft", "latent_dim=4", "backbone_dropout=none"])
    assert list(parsed) == ["backbone_dropout", "latent_dim", "mode_target"]
    assert mo.describe(parsed) == "backbone_dropout=none, latent_dim=4, mode_target=soft"
    assert mo.describe({}) == "none"
    assert mo.describe({"detach_mode_head": True}) == "detach_mode_head=true"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("wings=2", "'wings' is not a Traj-LLM config field; valid keys: backbone_dropout,"),
        ("latent_dim=abc", "latent_dim expects an integer, got 'abc'"),
        ("latent_dim=1.5", "latent_dim expects an integer"),
        ("latent_dim=none", "latent_dim expects an integer"),  # not optional
        ("detach_mode_head=yes", r"detach_mode_head expects a boolean \(true/false/1/0\)"),
        ("mode_temperature=fast", "mode_temperature expects a finite number"),
        ("mode_temperature=nan", "mode_temperature expects a finite number"),
        ("backbone_dropout=lots", "backbone_dropout expects a finite number or none"),
        ("latent_dim", "expected KEY=VALUE"),
        ("=3", "expected KEY=VALUE"),
    ],
)
def test_bad_options_are_config_errors(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as error:
        mo.parse_model_options([text])
    assert str(error.value).startswith("--model-option")


def test_a_key_given_twice_is_an_error() -> None:
    with pytest.raises(ConfigError, match="latent_dim is given twice"):
        mo.parse_model_options(["latent_dim=4", "latent_dim=8"])


@pytest.mark.parametrize(
    ("key", "flag"),
    [
        ("variant", "--variant"),
        ("num_modes", "--k"),
        ("seed", "--seed"),
        ("backbone", "--backbone"),
        ("backbone_path", "--backbone-path"),
        ("history_steps", "fixed by the data"),
        ("future_steps", "fixed by the data"),
        ("num_agent_types", "fixed by the data"),
    ],
)
def test_structural_fields_are_refused_with_the_proper_flag(key: str, flag: str) -> None:
    with pytest.raises(ConfigError, match=f"'{key}' cannot be a model option: it is .*{flag}"):
        mo.parse_model_options([f"{key}=1"])
    assert key not in mo.overridable()


def test_every_other_field_is_overridable() -> None:
    from dataclasses import fields

    from trajllm.config import TrajLLMConfig

    names = {f.name for f in fields(TrajLLMConfig)}
    assert set(mo.overridable()) == names - set(mo.REFUSED)
    assert set(mo.REFUSED) <= names  # no refusal of a field that does not exist
    assert {"mode_target", "mode_temperature", "detach_mode_head", "lane_checkpoint"} <= set(
        mo.overridable()
    )


def test_check_validates_against_the_preset_and_canonicalises() -> None:
    assert mo.check_model_options({"lora_alpha": 4, "mode_target": "soft"}, "tiny") == {
        "lora_alpha": 4.0,
        "mode_target": "soft",
    }
    with pytest.raises(ConfigError, match=r"mode_target=hard \(preset tiny\): mode_target must"):
        mo.check_model_options({"mode_target": "hard"}, "tiny")
    # tiny has 4 heads: hidden 30 cannot be split; paper has 8 heads, 60 neither
    with pytest.raises(ConfigError, match="must be divisible by num_heads"):
        mo.check_model_options({"hidden": 30}, "tiny")
    with pytest.raises(ConfigError, match="latent_dim expects an integer"):
        mo.check_model_options({"latent_dim": "8"}, "tiny")  # the Python API is typed too
    with pytest.raises(ConfigError, match="cannot be a model option"):
        mo.check_model_options({"variant": "no_llm"}, "tiny")


def test_options_from_cli_merges_over_the_commands_own() -> None:
    """regress / demo keep their stored options; the flags given are set over them."""
    from trajbench.cli.commands.options import options_from_cli

    base = TrainingOptions(steps=9, model_options={"latent_dim": 4, "mode_target": "soft"})
    merged = options_from_cli(base, model_options=["latent_dim=2", "mode_temperature=2"])
    assert merged.model_options == {"latent_dim": 2, "mode_target": "soft", "mode_temperature": 2.0}
    assert merged.steps == 9
    assert options_from_cli(base).model_options == base.model_options
    assert options_from_cli(None).model_options == {}


# ------------------------------------------------------------------------ CLI


def _exit_code(argv: list[str], monkeypatch: pytest.MonkeyPatch) -> int:
    from trajbench import cli

    monkeypatch.setattr(sys, "argv", ["trajbench", *argv])
    with pytest.raises(SystemExit) as exit_info:
        cli.app()
    return int(exit_info.value.code or 0)


@pytest.mark.parametrize("command", ["train", "ablate", "fewshot"])
@pytest.mark.parametrize(
    ("option", "message"),
    [
        ("wings=2", "'wings' is not a Traj-LLM config field; valid keys:"),
        ("latent_dim=big", "latent_dim expects an integer, got 'big'"),
        ("num_modes=3", "'num_modes' cannot be a model option: it is set by --k"),
        ("variant=no_llm", "set by --variant"),
        ("mode_target=hard", "mode_target must be one of"),
    ],
)
def test_cli_exits_2_before_any_run(
    command: str,
    option: str,
    message: str,
    shards: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "out"
    argv = [command, "--shards", str(shards), "--out", str(out), "--model-option", option]
    assert _exit_code(argv, monkeypatch) == 2
    err = capsys.readouterr().err
    assert "--model-option" in err and message in " ".join(err.split())
    assert not out.exists()


@pytest.mark.parametrize("command", ["demo", "regress"])
def test_demo_and_regress_take_the_flag_and_exit_2_on_a_bad_one(
    command: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    where = tmp_path / "w"
    place = ["--out", str(where)] if command == "demo" else ["--workdir", str(where)]
    assert _exit_code([command, *place, "--model-option", "top_c=many"], monkeypatch) == 2
    assert "--model-option top_c=many: top_c expects an integer" in capsys.readouterr().err
    assert not where.exists()


def test_train_refuses_model_options_for_the_lstm(
    shards: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "lstm"
    argv = ["train", "--shards", str(shards), "--out", str(out), "--model", "lstm"]
    assert _exit_code([*argv, "--model-option", "mode_target=soft"], monkeypatch) == 2
    assert "applies to Traj-LLM only" in capsys.readouterr().err
    assert not out.exists()


def test_the_lstm_factory_refuses_model_options_too(tmp_path: Path) -> None:
    from trajbench.harness.experiment import RunConfig
    from trajbench.harness.experiment.models import _build_lstm

    config = RunConfig(
        shards="s", out="o", model="lstm", training=TrainingOptions(model_options={"hidden": 8})
    )
    with pytest.raises(ConfigError, match="do not apply to the LSTM baseline"):
        _build_lstm(config)


@pytest.mark.parametrize("command", ["train", "ablate", "fewshot", "demo", "regress"])
def test_help_documents_the_flag(command: str) -> None:
    from trajbench.cli import _app

    result = CliRunner().invoke(_app, [command, "--help"], env={"COLUMNS": "240"})
    assert result.exit_code == 0
    text = " ".join(result.output.replace("│", " ").split())
    assert "--model-option" in text and "KEY=VALUE" in text
    assert "mode_target=soft" in text
    assert "the LSTM baseline has its own config" in text


# ------------------------------------------------------------------------ identity


def _settings(shards: Path, out: Path, **training: Any) -> sweep.SweepSettings:
    return sweep.SweepSettings(
        shards=shards,
        out=out,
        training=TrainingOptions(batch_size=4, **training),
        ks=(5,),
        seeds=(0,),
        progress=False,
    )


def _hash_before_model_options(settings: sweep.SweepSettings) -> str:
    """The settings hash as it was computed before model options existed (commit
    d15218f): sha256 of the data folder and the learning options, 10 hex digits."""
    values = settings.training.resolved().to_dict()
    # ``compile`` came later still and is not learned either: it did not exist then
    for name in ("device", "threads", "report_split", "model_options", "compile"):
        values.pop(name)
    key = {"shards": str(Path(settings.shards).resolve()), **values}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]


SPECS = (
    sweep.RunSpec("trajllm", "full", 5, 1.0, 0),
    sweep.RunSpec("trajllm", "no_llm", 10, 0.5, 1, steps=80),
    sweep.RunSpec("lstm", "full", 5, 1.0, 0),
)


# tiny's base: the preset without the options it turns on itself (trajllm.config)
TINY_BASE = {"mode_prior": "none", "trajectory_anchor": "none"}
TINY_DEFAULTS_SUFFIX = mo.identity_suffix(preset_options("tiny"))


def test_identity_is_unchanged_for_the_base_config(shards: Path, tmp_path: Path) -> None:
    """The preset's base config keeps the names runs had before model options existed;
    the preset as it is (tiny turns two options on) is named by those options."""
    settings = _settings(shards, tmp_path, model_options=TINY_BASE)
    default = _settings(shards, tmp_path)
    assert settings.fingerprint() == _hash_before_model_options(settings)
    assert default.fingerprint() == settings.fingerprint()
    for spec in SPECS:
        assert sweep.run_name(spec, settings) == spec.name
        suffix = TINY_DEFAULTS_SUFFIX if spec.model == "trajllm" else ""
        assert sweep.run_name(spec, default) == spec.name + suffix
    # the names of d15218f, written out
    assert [s.name for s in SPECS] == [
        "trajllm-full-k5-f1-s0",
        "trajllm-no_llm-k10-f0.5-s1-n80",
        "lstm-full-k5-f1-s0",
    ]


def test_a_model_option_changes_the_traj_llm_runs_only(shards: Path, tmp_path: Path) -> None:
    plain = _settings(shards, tmp_path, model_options=TINY_BASE)
    soft = _settings(shards, tmp_path, model_options={**TINY_BASE, "mode_target": "soft"})
    hot = _settings(
        shards,
        tmp_path,
        model_options={**TINY_BASE, "mode_target": "soft", "mode_temperature": 2.0},
    )
    # the folder shared by every run of the sweep keeps its hash (the LSTM's runs live there)
    assert plain.runs_dir() == soft.runs_dir() == hot.runs_dir()
    names = {
        label: [sweep.run_name(spec, s) for spec in SPECS]
        for label, s in (("plain", plain), ("soft", soft), ("hot", hot))
    }
    for label in ("soft", "hot"):
        assert names[label][2] == "lstm-full-k5-f1-s0"  # the LSTM is not Traj-LLM
        for name, before in zip(names[label][:2], names["plain"][:2], strict=True):
            assert name.startswith(before + "-mo") and len(name) == len(before) + 11
    assert names["soft"][:2] != names["hot"][:2]
    # the identity is the typed value: 2 and 2.0 for a float field are the same run
    two = _settings(
        shards, tmp_path, model_options={**TINY_BASE, "mode_target": "soft", "mode_temperature": 2}
    )
    two.validate()
    assert sweep.run_name(SPECS[0], two) == names["hot"][0]


def test_the_lstm_is_trained_without_the_model_options(
    shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from trajbench.harness import experiment

    seen: list[experiment.RunConfig] = []

    def fake_train(config: experiment.RunConfig, **_: Any) -> str:
        seen.append(config)
        return str(config.out)

    monkeypatch.setattr(experiment, "train", fake_train)
    settings = _settings(shards, tmp_path, model_options={"latent_dim": 4})
    runner = sweep.ExperimentRunner()
    runner.train(SPECS[0], settings, tmp_path / "a")
    runner.train(SPECS[2], settings, tmp_path / "b")
    assert seen[0].training.model_options == {"latent_dim": 4}
    assert seen[1].training.model_options == {}
    assert replace(seen[1].training, model_options={"latent_dim": 4}) == seen[0].training


# ------------------------------------------------------------------------ sweep tables


class RecordingRunner:
    """Writes what the trainer writes (config.json, DONE, metrics) and records each
    run directory and the model options it was asked to train with."""

    def __init__(self) -> None:
        self.trained: dict[str, dict[str, Any]] = {}

    def train(self, spec: sweep.RunSpec, settings: sweep.SweepSettings, run_dir: Path) -> Path:
        self.trained[run_dir.name] = dict(settings.training.model_options)
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(
            run_dir / "config.json",
            {"run": {"shards": str(settings.shards)}, "model": {"trainable_parameters": 10}},
        )
        (run_dir / "DONE").write_text("{}")
        return run_dir

    def evaluate(
        self, run_dir: Path, split: str, checkpoint: str = "best", out_dir: Path | None = None
    ) -> dict[str, Any]:
        k = 10 if "-k10-" in run_dir.name else 5
        metrics = {
            f"{m}_{kk}": 1.0 for kk in (1, k) for m in sweep.METRICS
        }  # per-sample file omitted: no intervals needed here
        atomic_write_json(run_dir / f"metrics_{split}.json", {"metrics": metrics})
        return {"metrics": metrics}


def test_the_tables_say_which_model_options_were_set(
    shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import trajbench.harness.sweep.ablation as ablation

    monkeypatch.setattr(ablation, "trainable_parameters", lambda spec, settings: 10)
    preset_note = "(mode_prior, trajectory_anchor: preset tiny's defaults)"
    cases = (
        ("base", TINY_BASE),
        ("default", {}),
        ("soft", {"mode_target": "soft"}),
    )
    for label, options in cases:
        out = tmp_path / label
        runner = RecordingRunner()
        config = sweep.AblationConfig(
            _settings(shards, out, steps=2, model_options=options),
            variants=("no_llm", "full"),
            baselines=(),
        )
        outcome = sweep.run_ablation(config, runner=runner)
        markdown = outcome.tables["ablation_k5"]["md"].read_text()
        sidecar = outcome.tables["ablation_k5"]["provenance"].read_text()
        provenance = json.loads(outcome.tables["ablation_k5"]["json"].read_text())["provenance"]
        trajllm = [n for n in runner.trained if n.startswith("trajllm-")]
        assert len(trajllm) == 2
        assert all(runner.trained[n] == options for n in trajllm)
        assert "lstm-full-k5-f1-s0" in runner.trained  # the LSTM's folder is unchanged
        if label == "base":
            assert "model options: none" in sidecar and "Model options" not in markdown
            assert provenance["extra"]["model options"] == "none"
            assert sorted(trajllm) == ["trajllm-full-k5-f1-s0", "trajllm-no_llm-k5-f1-s0"]
            continue
        shown = (
            "mode_prior=constant_velocity, trajectory_anchor=constant_velocity"
            if label == "default"
            else "mode_prior=constant_velocity, mode_target=soft, "
            "trajectory_anchor=constant_velocity"
        )
        assert f"model options: {shown} {preset_note}" in sidecar
        assert f"Model options beyond the paper ({shown} {preset_note}): on every" in markdown
        assert provenance["extra"]["model options"] == f"{shown} {preset_note}"
        assert all("-mo" in n for n in trajllm)
        if label == "default":  # the preset's options alone: the name says them
            assert all(n.endswith(TINY_DEFAULTS_SUFFIX) for n in trajllm)


# ------------------------------------------------------------------------ the model


def test_options_apply_after_the_preset_and_the_variant() -> None:
    from trajbench.harness.experiment import RunConfig
    from trajbench.harness.experiment.models import _trajllm_config

    options = {"mode_target": "soft", "backbone_dropout": None, "latent_dim": 4}
    for variant in ("full", "no_llm", "no_lane"):
        config = _trajllm_config(
            RunConfig(
                shards="s",
                out="o",
                variant=variant,
                k=10,
                training=TrainingOptions(model_options=options),
            )
        )
        assert config.variant == variant and config.num_modes == 10 and config.top_c == 4
        assert (config.mode_target, config.backbone_dropout, config.latent_dim) == ("soft", None, 4)
    plain = _trajllm_config(RunConfig(shards="s", out="o"))
    assert (plain.mode_target, plain.backbone_dropout, plain.latent_dim) == ("winner", 0.1, 8)


@pytest.mark.slow
def test_a_tiny_run_records_the_option_in_its_config(shards: Path, tmp_path: Path) -> None:
    """Two optimizer steps through the CLI: the built model's config and the run's
    training options in config.json carry the options."""
    from trajbench.cli import _app

    out = tmp_path / "run"
    args = ["train", "--shards", str(shards), "--out", str(out), "--steps", "2"]
    args += ["--batch-size", "4", "--max-agents", "4", "--max-lanes", "16", "--quiet"]
    args += ["--model-option", "mode_target=soft", "--model-option", "detach_mode_head=true"]
    result = CliRunner().invoke(_app, args)
    assert result.exit_code == 0, result.output
    record = json.loads((out / "config.json").read_text())
    model = record["model"]["config"]
    assert model["mode_target"] == "soft" and model["detach_mode_head"] is True
    assert record["run"]["training"]["model_options"] == {
        "detach_mode_head": True,
        "mode_target": "soft",
    }
