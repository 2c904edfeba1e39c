"""Your own model through the plug-in path: ``--model package.module:factory`` trains,
evaluates (rebuilt from its checkpoint by the factory) and shows up in an ablation
table; a baseline of your own takes the same path. The package is tests/plugin_model."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest
from shard_fixtures import write_shard_folder
from test_sweep import FakeRunner, _settings

from trajbench.core.errors import ConfigError
from trajbench.harness import experiment, sweep
from trajbench.harness.experiment.models import is_plugin
from trajbench.harness.options import TrainingOptions

PLUGIN = "plugin_model.model:build"


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_shard_folder(
        tmp_path_factory.mktemp("data") / "shards", {"mini_train": 16, "mini_val": 8}
    )


def _config(shards: Path, out: Path) -> experiment.RunConfig:
    training = TrainingOptions(
        steps=4, batch_size=4, eval_every=2, max_agents=8, max_lanes=16, threads=1
    )
    return experiment.RunConfig(str(shards), str(out), model=PLUGIN, k=3, training=training)


def test_a_plugin_model_trains_and_evaluates_from_its_checkpoint(
    shards: Path, tmp_path: Path
) -> None:
    run = experiment.train(_config(shards, tmp_path / "run"), progress=False)
    record = json.loads((run / "config.json").read_text())
    assert record["run"]["model"] == PLUGIN
    assert record["model"]["config"] == {"k": 3}
    assert record["model"]["backbone"] == "none (plug-in model)"
    # the factory's MLP: 15 -> 64, 64 -> 3 * 12 * 2 paths, 64 -> 3 logits
    assert record["model"]["trainable_parameters"] == (15 * 64 + 64) + (64 * 72 + 72) + (64 * 3 + 3)
    result = experiment.evaluate(run, split="mini_val", per_checkpoint=True)
    assert result["num_samples"] == 8 and result["provenance"]["model"] == PLUGIN
    # the rebuilt model predicts what the trained one did: the same metrics twice
    again = experiment.evaluate(run, split="mini_val", checkpoint="last", per_checkpoint=True)
    assert again["metrics"] == result["metrics"]  # no selection split: best is the last
    assert (run / "metrics_mini_val_best.json").is_file()
    assert (run / "metrics_mini_val_last.json").is_file()


def test_a_plugin_that_does_not_import_or_is_no_model_names_the_fix(
    shards: Path, tmp_path: Path
) -> None:
    config = _config(shards, tmp_path / "a")
    config.model = "no_such_package.model:build"
    with pytest.raises(ConfigError, match="cannot import 'no_such_package.model'.*PYTHONPATH"):
        experiment.train(config, progress=False)
    config.model = "plugin_model.model:HISTORY"  # an int, not a factory
    with pytest.raises(ConfigError, match="no callable 'HISTORY'"):
        experiment.train(config, progress=False)
    config.model = "mymodel"
    with pytest.raises(ConfigError, match="package.module:factory"):
        experiment.train(config, progress=False)
    assert not is_plugin("lstm") and is_plugin(PLUGIN)
    assert not (tmp_path / "a").exists()


class PluginAndFakeRunner(FakeRunner):
    """The plug-in runs are trained and evaluated for real; the Traj-LLM variants are
    the fast stand-ins of the sweep tests."""

    real = sweep.ExperimentRunner()

    def train(self, spec: sweep.RunSpec, settings: sweep.SweepSettings, run_dir: Path) -> Path:
        if spec.model == PLUGIN:
            return self.real.train(spec, settings, run_dir)
        return super().train(spec, settings, run_dir)

    def evaluate(
        self, run_dir: Path, split: str, checkpoint: str = "best", out_dir: Path | None = None
    ) -> Any:
        if run_dir.name.startswith("plugin_model."):
            return self.real.evaluate(run_dir, split, checkpoint, out_dir)
        return super().evaluate(run_dir, split, checkpoint, out_dir)


def test_a_plugin_model_shows_up_in_the_ablation_table(shards: Path, tmp_path: Path) -> None:
    settings = _settings(
        shards, tmp_path, ks=(3,), steps=4, eval_every=2, max_agents=8, max_lanes=16, threads=1
    )
    config = sweep.AblationConfig(
        settings, variants=("full",), baselines=(), learned_baselines=(PLUGIN,)
    )
    outcome = sweep.run_ablation(config, runner=PluginAndFakeRunner())
    plugin_run = next(r for r in outcome.runs if r.spec.model == PLUGIN)
    assert Path(plugin_run.run_dir).name == "plugin_model.model.build-full-k3-f1-s0"
    evaluated = json.loads((Path(plugin_run.run_dir) / "metrics_mini_val.json").read_text())
    rows = {
        r["model"]: r for r in json.loads(outcome.tables["ablation_k3"]["json"].read_text())["rows"]
    }
    row = rows[f"{PLUGIN} (plug-in)"]
    assert row["minADE_3"]["mean"] == pytest.approx(evaluated["metrics"]["minADE_3"])
    assert row["params"] == plugin_run.trainable_parameters and row["seeds"] == 1
    assert "delta_minADE_3" in row  # compared with Traj-LLM like the LSTM
    assert row["converged"] == "too short to tell"  # evaluated at steps 2 and 4 only


def test_a_plugin_baseline_takes_the_same_path(
    shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from trajbench import baselines

    module = type(sys)("my_baselines")
    module.standing = lambda: baselines.ConstantVelocity()  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "my_baselines", module)
    predictor = baselines.get_baseline("my_baselines:standing")
    assert isinstance(predictor, baselines.ConstantVelocity)
    results = sweep.evaluate_baselines(
        ("my_baselines:standing",), _settings(shards, tmp_path, ks=(3,)), split="mini_val"
    )
    reference = sweep.evaluate_baselines(
        ("constant_velocity",), _settings(shards, tmp_path / "b", ks=(3,)), split="mini_val"
    )
    assert results[0].metrics == reference[0].metrics
    with pytest.raises(ConfigError, match="package.module:factory"):
        baselines.get_baseline("nope")
