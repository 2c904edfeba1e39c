"""The regression check: passes on the committed baseline, catches planted regressions.

The one full measurement of a CI run is ``trajbench regress`` in scripts/test.sh (the
unperturbed run must reproduce the committed baseline). Here one cheap real run (the
committed seeds, 8 steps each) plants a regression in the model and in the baselines,
and the other tests check the comparison, the seed mean, the measured tolerance, the
table and ``--update`` on planted numbers.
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

from trajbench.cli import _app
from trajbench.core.errors import ConfigError, DataError
from trajbench.harness import regress
from trajbench.harness.sweep import evaluate_predictor
from trajbench.interface import Prediction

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
        per_seed={int(s): dict(v) for s, v in committed["per_seed"].items()},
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

    def measure(
        config: regress.RegressConfig, workdir: Any = None, progress: bool = False, **kwargs: Any
    ) -> Any:
        seen.append(real_measure(config, workdir, progress, **kwargs))
        return seen[-1]

    def turned_baseline(name: str, **kwargs: Any) -> Turned:
        from trajbench.baselines import get_baseline

        return Turned(get_baseline(name, **kwargs), PLANTED_TURN)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(regress, "measure", measure)
        patch.setattr(regress.measurement, "get_baseline", turned_baseline)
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


def test_the_model_is_checked_as_the_mean_over_the_committed_seeds(
    planted_run: tuple[Any, regress.Measurement, Path], committed: dict[str, Any]
) -> None:
    _, measurement, workdir = planted_run
    seeds = tuple(committed["config"]["seeds"])
    assert len(seeds) >= 2 and tuple(measurement.per_seed) == seeds  # the check's seeds only
    assert all((workdir / f"run-seed{s}").is_dir() for s in seeds)
    model = sorted(n for n in measurement.metrics if n.startswith("trajllm_"))
    assert len(model) == 3
    for name in model:
        values = [measurement.per_seed[s][name] for s in seeds]
        assert len(set(values)) == len(values), name  # the seeds give different runs
        assert measurement.metrics[name] == pytest.approx(sum(values) / len(values), rel=1e-12)


def test_the_unperturbed_baselines_reproduce_the_committed_numbers(
    planted_run: tuple[Any, regress.Measurement, Path], committed: dict[str, Any]
) -> None:
    # the planted run's data is not perturbed: the committed baselines' numbers come back
    # from it (the model's come back in the full run of scripts/test.sh)
    _, measurement, workdir = planted_run
    assert measurement.data_fingerprint == committed["data_fingerprint"]
    config = regress.RegressConfig.from_dict(committed["config"])
    from trajbench.baselines import get_baseline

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


def test_the_committed_baseline_holds_its_seeds_and_measured_spread(
    committed: dict[str, Any],
) -> None:
    config = regress.RegressConfig.from_dict(committed["config"])
    per_seed = {int(s): v for s, v in committed["per_seed"].items()}
    assert sorted(per_seed) == sorted(config.spread_seeds)
    assert len(config.spread_seeds) > len(config.seeds) >= 2
    mean = regress.seed_mean(per_seed, config.seeds)
    assert sorted(mean) == sorted(n for n in committed["metrics"] if n.startswith("trajllm_"))
    for name, value in mean.items():
        assert committed["metrics"][name] == pytest.approx(value, rel=1e-12), name
    spread = committed["spread"]
    assert (spread["z"], spread["n"], spread["seeds"]) == (
        regress.SPREAD_Z,
        len(config.seeds),
        list(config.spread_seeds),
    )
    again = regress.spread_tolerance(per_seed, config.spread_seeds, len(config.seeds))
    assert spread["sd"] == pytest.approx(again["sd"]) and spread["allowed"] == pytest.approx(
        again["allowed"]
    )
    # the model's tolerance is the measured one where it is above the floor; the
    # baselines (exact numbers) keep the floor
    for c in regress.compare(committed["metrics"], committed):
        floor = 0.02 + 0.01 * abs(c.baseline or 0.0)
        expected = max(floor, spread["allowed"].get(c.name, 0.0))
        assert c.allowed == pytest.approx(expected), c.name
        if c.name.startswith("baseline_"):
            assert c.allowed == pytest.approx(floor), c.name


def test_update_refuses_a_rate_that_could_never_fail(
    measured: regress.Measurement, committed: dict[str, Any]
) -> None:
    config = regress.RegressConfig.from_dict(committed["config"])
    stuck = dict(measured.metrics, **{"trajllm_full/MR_endpoint_5": 0.98})  # a rate added
    planted = regress.Measurement(stuck, measured.data_fingerprint, 0.0, {}, measured.per_seed)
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
    monkeypatch.setattr(regress, "measure", lambda config, *args, **kwargs: measurement)
    return CliRunner().invoke(_app, ["regress", *args])


def test_a_planted_regression_fails_with_a_table(
    measured: regress.Measurement,
    committed: dict[str, Any],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # a baseline half of what the model can do (past the measured seed spread)
    path = tmp_path / "better.json"
    path.write_text(json.dumps(_planted(committed, measured.metrics, 0.5, "trajllm_")))
    result = _invoke(["--baseline", str(path)], measured, monkeypatch)
    assert result.exit_code == 1, result.output
    assert "REGRESSION" in result.output and "trajllm_full/minADE_5" in result.output
    assert "baseline_constant_velocity" not in result.output  # only what got worse is listed
    assert "--update" in result.output


def test_a_degraded_model_is_caught_past_the_measured_tolerance(
    measured: regress.Measurement, committed: dict[str, Any]
) -> None:
    # the baseline is this very measurement; the model then loses just over its measured
    # tolerance of minFDE (caught), or just under it (passes)
    baseline = _planted(committed, measured.metrics, 1.0, "")
    name = next(n for n in measured.metrics if n.startswith("trajllm_full/minFDE_"))
    allowed = committed["spread"]["allowed"][name]
    assert allowed > 0.02 + 0.01 * measured.metrics[name]  # above the fixed floor

    def status(loss: float) -> dict[str, str]:
        degraded = dict(measured.metrics, **{name: measured.metrics[name] + loss})
        return {c.name: c.status for c in regress.compare(degraded, baseline)}

    assert status(1.01 * allowed)[name] == "worse"
    assert {s for n, s in status(1.01 * allowed).items() if n != name} == {"ok"}
    assert set(status(0.99 * allowed).values()) == {"ok"}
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
    assert written["spread"]["allowed"] == pytest.approx(committed["spread"]["allowed"])
    assert written["per_seed"] == committed["per_seed"]
    # the stored configuration is kept (written in the current format: options in "training")
    assert regress.RegressConfig.from_dict(written["config"]) == regress.RegressConfig.from_dict(
        committed["config"]
    )
    assert written["format"] == regress.BASELINE_FORMAT and "commit" in written["produced_by"]


def test_regress_config_holds_training_options() -> None:
    from trajbench.harness.options import TrainingOptions

    default = regress.RegressConfig()
    assert isinstance(default.training, TrainingOptions)
    assert (default.training.steps, default.training.batch_size, default.training.threads) == (
        160,
        8,
        1,
    )
    assert default.training.select_split == "none" and default.val_split == "val"
    assert regress.RegressConfig.from_dict(default.to_dict()) == default
    given = regress.RegressConfig.from_dict({"k": 10, "training": {"batch_size": 4}})
    assert (given.k, given.training.batch_size, given.training.steps) == (10, 4, 160)
    with pytest.raises(ConfigError, match="unknown keys"):
        regress.RegressConfig.from_dict({"wings": 2})


def test_training_flags_reach_the_regression_run(
    measured: regress.Measurement,
    committed: dict[str, Any],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: list[regress.RegressConfig] = []

    def fake(config: regress.RegressConfig, *args: Any, **kwargs: Any) -> Any:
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


def test_seed_mean_and_the_measured_tolerance_by_hand() -> None:
    # three seeds of one wide metric (0, 2, 4 m: mean 2, sd 2) and one narrow (sd 1 mm)
    per_seed = {
        0: {"t/minADE_5": 0.0, "t/minFDE_5": 1.000},
        1: {"t/minADE_5": 2.0, "t/minFDE_5": 1.001},
        2: {"t/minADE_5": 4.0, "t/minFDE_5": 1.002},
        7: {"t/minADE_5": 9.0, "t/minFDE_5": 9.0},  # not a check seed
    }
    assert regress.seed_mean(per_seed, (0, 1, 2)) == pytest.approx(
        {"t/minADE_5": 2.0, "t/minFDE_5": 1.001}
    )
    assert regress.seed_mean(per_seed, (1,)) == {"t/minADE_5": 2.0, "t/minFDE_5": 1.001}
    with pytest.raises(DataError, match=r"no measurement for seeds \[5\]"):
        regress.seed_mean(per_seed, (0, 5))
    spread = regress.spread_tolerance(per_seed, (0, 1, 2), n=2, z=3.0)
    assert spread["sd"] == pytest.approx({"t/minADE_5": 2.0, "t/minFDE_5": 0.001})
    # z * sd * sqrt(2 / n) = 3 * 2 * 1 = 6 m; 3 * 0.001 * 1 = 3 mm
    assert spread["allowed"] == pytest.approx({"t/minADE_5": 6.0, "t/minFDE_5": 0.003})
    assert regress.spread_tolerance(per_seed, (0, 1, 2), n=8)["allowed"][
        "t/minADE_5"
    ] == pytest.approx(3.0)  # 3 * 2 * sqrt(2 / 8)
    baseline = {
        "metrics": {"t/minADE_5": 2.0, "t/minFDE_5": 1.001, "b/minADE_5": 2.0},
        "tolerance": {"distance": {"abs": 0.02, "rel": 0.01}},
        "spread": spread,
    }

    def status(ade: float, fde: float, base: float) -> dict[str, tuple[str, float]]:
        measured = {"t/minADE_5": ade, "t/minFDE_5": fde, "b/minADE_5": base}
        return {c.name: (c.status, c.allowed) for c in regress.compare(measured, baseline)}

    # the wide metric: 6 m measured; the narrow one and the spread-less one: the floor
    # 0.02 + 0.01 * |b| (0.03001 and 0.04 m) is the larger
    ok = status(7.99, 1.031, 2.039)
    assert ok == {
        "t/minADE_5": ("ok", pytest.approx(6.0)),
        "t/minFDE_5": ("ok", pytest.approx(0.03001)),
        "b/minADE_5": ("ok", pytest.approx(0.04)),
    }
    assert {n: s for n, (s, _) in status(8.01, 1.032, 2.041).items()} == dict.fromkeys(ok, "worse")
    assert status(-4.01, 1.0, 2.0)["t/minADE_5"][0] == "better"


def test_regress_config_checks_its_seeds() -> None:
    default = regress.RegressConfig()
    assert set(default.seeds) < set(default.spread_seeds)
    with pytest.raises(ConfigError, match="include the seeds"):
        regress.RegressConfig(seeds=(0, 9))
    with pytest.raises(ConfigError, match="distinct"):
        regress.RegressConfig(seeds=(1, 1))
    with pytest.raises(ConfigError, match="at least 3"):
        regress.RegressConfig(seeds=(0,), spread_seeds=(0, 1))
    with pytest.raises(ConfigError, match="include"):
        regress.measure(default, seeds=(0, 1))  # refused before any work
