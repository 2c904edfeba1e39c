"""The options a preset turns on beyond the paper (``tiny``: the mode prior and the
trajectory anchor) and the run identity that counts them: a run trained before a preset
turned an option on is never taken for one of the preset as it is now, the same config
reached by the preset or by ``--model-option`` is the same run, and the regression
baseline refuses a comparison with another model."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from trajbench.core.errors import ConfigError
from trajbench.harness import regress
from trajbench.harness.options import TrainingOptions
from trajbench.harness.sweep import RunSpec, SweepSettings
from trajbench.harness.sweep.model_options import describe_in_effect, identity_suffix
from trajbench.harness.sweep.settings import run_name
from trajllm.presets import PRESETS, base_preset, identity_options, preset, preset_options

BOTH = {"mode_prior": "constant_velocity", "trajectory_anchor": "constant_velocity"}


def test_tiny_turns_both_on_over_its_base_and_paper_stays_the_paper() -> None:
    assert preset_options("tiny") == BOTH
    assert preset_options("paper") == {} and preset_options("small") == {}
    for name in PRESETS:  # every preset declares its options, none by omission
        assert isinstance(preset_options(name), dict)
        assert preset(name) == replace(base_preset(name), **preset_options(name))
    tiny, base = preset("tiny"), base_preset("tiny")
    assert (tiny.mode_prior, tiny.trajectory_anchor) == ("constant_velocity",) * 2
    assert (base.mode_prior, base.trajectory_anchor) == ("none", "none")
    # everything else is the base: the options are the only difference
    assert replace(tiny, mode_prior="none", trajectory_anchor="none") == base
    assert preset("paper") == base_preset("paper")
    # an override still wins over the preset's option
    assert preset("tiny", trajectory_anchor="none").trajectory_anchor == "none"


@pytest.mark.parametrize(
    ("name", "options", "expected"),
    [
        ("tiny", {}, BOTH),
        ("tiny", BOTH, BOTH),  # given explicitly: the same config, the same identity
        ("tiny", {"trajectory_anchor": "none"}, {"mode_prior": "constant_velocity"}),
        ("tiny", {"mode_prior": "none", "trajectory_anchor": "none"}, {}),
        ("tiny", {"latent_dim": 4}, {**BOTH, "latent_dim": 4}),
        ("tiny", {"latent_dim": 8}, BOTH),
        ("paper", {}, {}),
        ("paper", {"mode_prior": "none"}, {}),  # equal to the base: no difference
        ("paper", {"mode_target": "soft"}, {"mode_target": "soft"}),
    ],
)
def test_identity_is_the_difference_from_the_base(name: str, options: dict, expected: dict) -> None:
    assert identity_options(name, options) == expected


def test_unknown_key_in_identity_is_refused() -> None:
    with pytest.raises(ConfigError, match="unknown Traj-LLM config keys"):
        identity_options("tiny", {"no_such_field": 1})


def _settings(tmp_path: Path, **model_options: object) -> SweepSettings:
    shards = tmp_path / "shards"
    shards.mkdir(exist_ok=True)
    return SweepSettings(
        shards=shards,
        out=tmp_path / "out",
        ks=(5,),
        seeds=(0,),
        progress=False,
        training=TrainingOptions(preset="tiny", model_options=dict(model_options)),
    )


def test_run_names_follow_the_model_not_how_it_was_asked_for(tmp_path: Path) -> None:
    spec = RunSpec("trajllm", "full", 5, 1.0, 0)
    default = run_name(spec, _settings(tmp_path))
    explicit = run_name(spec, _settings(tmp_path, **BOTH))
    base = run_name(spec, _settings(tmp_path, mode_prior="none", trajectory_anchor="none"))
    prior_only = run_name(spec, _settings(tmp_path, trajectory_anchor="none"))
    assert default == explicit == spec.name + identity_suffix(BOTH)
    # the base config keeps the name runs had before presets turned options on, so a
    # default run can never be the one trained under that name before
    assert base == spec.name and default != base
    assert prior_only == spec.name + identity_suffix({"mode_prior": "constant_velocity"})
    assert len({default, base, prior_only}) == 3
    lstm = RunSpec("lstm", "full", 5, 1.0, 0)
    assert run_name(lstm, _settings(tmp_path)) == lstm.name  # baselines never see them


def test_provenance_text_names_the_preset_defaults() -> None:
    assert describe_in_effect({}, "paper") == "none"
    assert describe_in_effect({"mode_prior": "none", "trajectory_anchor": "none"}, "tiny") == "none"
    text = describe_in_effect({}, "tiny")
    assert text.startswith("mode_prior=constant_velocity, trajectory_anchor=constant_velocity")
    assert "preset tiny's defaults" in text
    given = describe_in_effect({"latent_dim": 4, "trajectory_anchor": "none"}, "tiny")
    assert (
        given == "latent_dim=4, mode_prior=constant_velocity (mode_prior: preset tiny's defaults)"
    )


def test_regression_baseline_of_another_model_is_refused(tmp_path: Path) -> None:
    config = regress.RegressConfig()
    path = tmp_path / "regression.json"
    assert regress.model_identity(config) == identity_options("tiny", {})
    regress.check_model_identity(
        config, {"model_options_in_effect": regress.model_identity(config)}, path
    )
    # a file written before the key existed trained the preset's base
    with pytest.raises(ConfigError, match=r"regression.json: recorded with Traj-LLM options none"):
        regress.check_model_identity(config, {}, path)
    with pytest.raises(ConfigError, match="--update"):
        regress.check_model_identity(config, {"model_options_in_effect": {"mode_prior": "x"}}, path)
