"""The regression check: passes on the committed baseline, catches planted regressions.

The one full measurement of a CI run is ``trajbench regress`` in scripts/test.sh (the
unperturbed run must reproduce the committed baseline). Here one cheap real run plants a
regression in the model and in the baselines, and the other tests check the comparison,
the table and ``--update`` on planted numbers.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from typer.testing import CliRunner

from trajbench import regress
from trajbench.cli import _app
from trajbench.errors import ConfigError
from trajbench.interface import Prediction
from trajbench.sweep import evaluate_predictor

COMMITTED = regress.DEFAULT_BASELINE
# The planted regressions: the model's step budget cut short (a broken training knob; it
# also keeps the run cheap) and every baseline's prediction turned 30 degrees about the
# agent (a frame bug).
PLANTED_STEPS = 8
PLANTED_TURN = math.pi / 6


@pytest.fixture(scope="module")
def committed() -> dict[str, Any]:
    return regress.load_baseline(COMMITTED)


@pytest.fixture(scope="module")
def measured(committed: dict[str, Any]) -> regress.Measurement:
    """A planted measurement equal to the committed baseline's metrics.

    The one real measurement of a CI run (synth -> convert -> train -> evaluate) is
    ``trajbench regress --baseline leaderboards/regression.json`` in scripts/test.sh;
    these tests check the comparison, the table and ``--update`` on planted inputs.
    """
    return regress.Measurement(
        metrics={name: float(value) for name, value in committed["metrics"].items()},
        data_fingerprint=str(committed["data_fingerprint"]),
        seconds=0.0,
    )


class Turned:
    """A predictor whose trajectories are ``inner``'s rotated by ``angle`` about the
    agent's current position (the agent frame's origin); probabilities unchanged."""

    def __init__(self, inner: Any, angle: float) -> None:
        self.inner, self.angle = inner, angle
        self.name = f"turned {getattr(inner, 'name', type(inner).__name__)}"

    def predict(self, batch: Any, num_modes: int) -> Prediction:
        prediction = self.inner.predict(batch, num_modes)
        c, s = math.cos(self.angle), math.sin(self.angle)
        rotation = torch.tensor([[c, -s], [s, c]], dtype=prediction.trajectories.dtype)
        return Prediction(prediction.trajectories @ rotation.T, prediction.probabilities)


@pytest.fixture(scope="module")
def planted_run(
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[tuple[Any, regress.Measurement, Path]]:
    """``trajbench regress`` against the committed baseline, for real (synthesize,
    convert, train, evaluate) but with the planted regressions: ``--steps 8`` and the
    baselines turned. Returns (CLI result, the measurement, its workdir)."""
    workdir = tmp_path_factory.mktemp("regress-planted")
    seen: list[regress.Measurement] = []
    real_measure = regress.measure

    def measure(config: regress.RegressConfig, workdir: Any = None, progress: bool = False) -> Any:
        seen.append(real_measure(config, workdir, progress))
        return seen[-1]

    def turned_baseline(name: str, **kwargs: Any) -> Turned:
        from baselines import get_baseline

        return Turned(get_baseline(name, **kwargs), PLANTED_TURN)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(regress, "measure", measure)
        patch.setattr(regress, "get_baseline", turned_baseline)
        args = ["--baseline", str(COMMITTED), "--steps", str(PLANTED_STEPS)]
        result = CliRunner().invoke(_app, ["regress", *args, "--workdir", str(workdir)])
    assert len(seen) == 1, result.output
    yield result, seen[0], workdir


def test_a_planted_regression_moves_every_checked_number(
    planted_run: tuple[Any, regress.Measurement, Path], committed: dict[str, Any]
) -> None:
    result, measurement, _ = planted_run
    comparisons = regress.compare(measurement.metrics, committed)
    assert {c.name for c in comparisons} == set(committed["metrics"])
    not_worse = [c for c in comparisons if c.status != "worse"]
    assert not not_worse, regress.render(not_worse)
    assert result.exit_code == 1, result.output
    n = len(committed["metrics"])
    assert f"{n} of {n} metrics got worse" in " ".join(result.output.split())


def test_the_unperturbed_baselines_reproduce_the_committed_numbers(
    planted_run: tuple[Any, regress.Measurement, Path], committed: dict[str, Any]
) -> None:
    # the planted run's data is not perturbed: the committed baselines' numbers come back
    # from it (the model's come back in the full run of scripts/test.sh)
    _, measurement, workdir = planted_run
    assert measurement.data_fingerprint == committed["data_fingerprint"]
    config = regress.RegressConfig.from_dict(committed["config"])
    from baselines import get_baseline

    measured = {}
    for name in config.baselines:
        values = evaluate_predictor(
            get_baseline(name),
            workdir / "shards",
            config.val_split,
            config.k,
            max_agents=config.training.max_agents,
            max_lanes=config.training.max_lanes,
        )
        measured.update({f"baseline_{name}/{m}_{config.k}": v for m, v in values.items()})
    expected = {n: v for n, v in committed["metrics"].items() if n.startswith("baseline_")}
    assert expected and set(expected) <= set(measured)
    for name, value in expected.items():
        assert measured[name] == pytest.approx(value, rel=1e-9, abs=1e-9), name


def test_the_committed_baseline_checks_only_numbers_that_can_fail(
    committed: dict[str, Any],
) -> None:
    config = regress.RegressConfig.from_dict(committed["config"])
    assert sorted(committed["metrics"]) == list(regress.checked_metrics(config))
    assert config == regress.RegressConfig()  # committed with the code's default settings
    assert regress.unfailable(committed["metrics"], committed["tolerance"]) == []
    for c in regress.compare(committed["metrics"], committed):
        assert c.baseline is not None and c.baseline > c.allowed, c.name  # off the bound 0
        if regress.metric_kind(c.name) == "rate":
            assert c.baseline + c.allowed < 1.0, c.name  # off the bound 1
    assert not any("MR_nuscenes" in n for n in committed["metrics"])


def test_update_refuses_a_rate_that_could_never_fail(
    measured: regress.Measurement, committed: dict[str, Any]
) -> None:
    config = regress.RegressConfig.from_dict(committed["config"])
    stuck = dict(measured.metrics, **{"trajllm_full/MR_endpoint_5": 0.98})  # a rate added
    planted = regress.Measurement(stuck, measured.data_fingerprint, 0.0)
    with pytest.raises(ConfigError, match="MR_endpoint_5.*could never fail"):
        regress.baseline_payload(config, planted, committed)
    assert regress.unfailable({"m/MR_endpoint_5": 0.96, "m/minFDE_5": 3.0}, {}) == []
    assert regress.unfailable({"m/MR_endpoint_5": 34 / 35}, {}) == ["m/MR_endpoint_5"]


def test_the_committed_baseline_covers_the_model_and_the_baselines(
    measured: regress.Measurement, committed: dict[str, Any]
) -> None:
    comparisons = regress.compare(measured.metrics, committed)
    assert not regress.failed(comparisons), regress.render(comparisons)
    assert {c.name for c in comparisons} == set(committed["metrics"])
    assert any(c.name.startswith("trajllm_full/minADE_") for c in comparisons)
    assert any(c.name.startswith("baseline_constant_velocity/") for c in comparisons)


def _planted(
    baseline: dict[str, Any], metrics: dict[str, float], factor: float, prefix: str
) -> dict[str, Any]:
    """The baseline file with ``metrics`` (the measurement), those named ``prefix*`` scaled."""
    planted = json.loads(json.dumps(baseline))
    planted["metrics"] = {n: v * factor if n.startswith(prefix) else v for n, v in metrics.items()}
    return planted


def _invoke(
    args: list[str], measurement: regress.Measurement, monkeypatch: pytest.MonkeyPatch
) -> Any:
    monkeypatch.setattr(
        regress, "measure", lambda config, workdir=None, progress=False: measurement
    )
    return CliRunner().invoke(_app, ["regress", *args])


def test_a_planted_regression_fails_with_a_table(
    measured: regress.Measurement,
    committed: dict[str, Any],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # a baseline 20 % better than the model can do
    path = tmp_path / "better.json"
    path.write_text(json.dumps(_planted(committed, measured.metrics, 0.8, "trajllm_")))
    result = _invoke(["--baseline", str(path)], measured, monkeypatch)
    assert result.exit_code == 1, result.output
    assert "REGRESSION" in result.output and "trajllm_full/minADE_5" in result.output
    assert "baseline_constant_velocity" not in result.output  # only what got worse is listed
    assert "--update" in result.output


def test_a_degraded_model_is_caught(
    measured: regress.Measurement, committed: dict[str, Any]
) -> None:
    # the baseline is this very measurement; the model then loses 0.5 m of minFDE
    baseline = _planted(committed, measured.metrics, 1.0, "")
    degraded = dict(measured.metrics)
    name = next(n for n in degraded if n.startswith("trajllm_full/minFDE_"))
    degraded[name] += 0.5
    status = {c.name: c.status for c in regress.compare(degraded, baseline)}
    assert status[name] == "worse" and {s for n, s in status.items() if n != name} == {"ok"}
    assert regress.failed(regress.compare(degraded, baseline))
    assert not regress.failed(regress.compare(measured.metrics, baseline))


def test_improvement_passes_and_says_how_to_update(
    measured: regress.Measurement,
    committed: dict[str, Any],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    path = tmp_path / "worse.json"
    path.write_text(json.dumps(_planted(committed, measured.metrics, 1.2, "baseline_")))
    result = _invoke(["--baseline", str(path)], measured, monkeypatch)
    assert result.exit_code == 0, result.output
    assert (
        "improved" in result.output
        and f"trajbench regress --baseline {path} --update" in result.output
    )


def test_update_writes_the_measurement_and_keeps_the_tolerance(
    measured: regress.Measurement,
    committed: dict[str, Any],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    path = tmp_path / "baseline.json"
    custom = dict(
        committed,
        tolerance={"distance": {"abs": 0.1, "rel": 0.0}, "rate": {"abs": 0.2, "rel": 0.0}},
    )
    path.write_text(json.dumps(custom))
    result = _invoke(["--baseline", str(path), "--update"], measured, monkeypatch)
    assert result.exit_code == 0, result.output
    written = json.loads(path.read_text())
    assert written["metrics"] == pytest.approx(measured.metrics)
    assert written["tolerance"] == custom["tolerance"]
    # the stored configuration is kept (written in the current format: options in "training")
    assert regress.RegressConfig.from_dict(written["config"]) == regress.RegressConfig.from_dict(
        committed["config"]
    )
    assert written["format"] == regress.BASELINE_FORMAT and "commit" in written["produced_by"]


def test_regress_config_holds_training_options_and_reads_the_old_flat_form() -> None:
    from trajbench.training import TrainingOptions

    default = regress.RegressConfig()
    assert isinstance(default.training, TrainingOptions)
    assert (default.training.steps, default.training.batch_size, default.training.threads) == (
        160,
        8,
        1,
    )
    assert default.training.select_split == "none" and default.val_split == "val"
    assert regress.RegressConfig.from_dict(default.to_dict()) == default
    flat = {"epochs": 8, "batch_size": 4, "max_agents": 6, "val_split": "val", "k": 10}
    old = regress.RegressConfig.from_dict(flat)
    assert (old.k, old.training.batch_size, old.training.max_agents) == (10, 4, 6)
    assert old.training.steps == 160  # epochs are no budget any more: the default steps
    with pytest.raises(ConfigError, match="unknown keys"):
        regress.RegressConfig.from_dict({"wings": 2})


def test_training_flags_reach_the_regression_run(
    measured: regress.Measurement,
    committed: dict[str, Any],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: list[regress.RegressConfig] = []

    def fake(config: regress.RegressConfig, workdir: Any = None, progress: bool = False) -> Any:
        seen.append(config)
        return measured

    monkeypatch.setattr(regress, "measure", fake)
    path = tmp_path / "baseline.json"
    path.write_text(json.dumps(committed))
    args = ["regress", "--baseline", str(path), "--steps", "5", "--lr", "0.01"]
    result = CliRunner().invoke(_app, [*args, "--precision", "bf16", "--no-decay-exclusions"])
    assert result.exit_code == 0, result.output
    training = seen[0].training
    assert (training.steps, training.lr, training.precision) == (5, 0.01, "bf16")
    assert training.decay_exclusions is False
    assert (
        training.batch_size
        == regress.RegressConfig.from_dict(committed["config"]).training.batch_size
    )
    result = CliRunner().invoke(_app, ["regress", "--baseline", str(path), "--steps", "0"])
    assert result.exit_code != 0 and "--steps" in str(result.exception)


def test_missing_metric_fails_and_missing_baseline_file_is_a_clear_error(
    committed: dict[str, Any], tmp_path: Path
) -> None:
    some = dict(list(committed["metrics"].items())[1:])
    status = regress.compare(some, committed)
    assert [c.status for c in status if c.name == next(iter(committed["metrics"]))] == ["missing"]
    assert regress.failed(status)
    result = CliRunner().invoke(_app, ["regress", "--baseline", str(tmp_path / "none.json")])
    assert result.exit_code != 0 and "--update" in str(result.exception)


def test_tolerance_is_absolute_plus_relative() -> None:
    baseline = {
        "metrics": {"m/minADE_5": 2.0, "m/MR_endpoint_5": 0.5},
        "tolerance": {"distance": {"abs": 0.1, "rel": 0.05}, "rate": {"abs": 0.02, "rel": 0.0}},
    }

    def status(ade: float, mr: float) -> dict[str, str]:
        return {
            c.name: c.status
            for c in regress.compare({"m/minADE_5": ade, "m/MR_endpoint_5": mr}, baseline)
        }

    assert status(2.2, 0.52) == {"m/minADE_5": "ok", "m/MR_endpoint_5": "ok"}  # allowed 0.2 / 0.02
    assert status(2.21, 0.53) == {"m/minADE_5": "worse", "m/MR_endpoint_5": "worse"}
    assert status(1.79, 0.47) == {"m/minADE_5": "better", "m/MR_endpoint_5": "better"}
    assert {
        c.status
        for c in regress.compare(
            {"m/minADE_5": 2.0, "m/MR_endpoint_5": 0.5, "x/minFDE_5": 1.0}, baseline
        )
    } == {"ok", "new"}
