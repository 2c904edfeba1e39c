"""The committed baseline file: reading and checking it (:func:`load_baseline`,
:func:`check_model_identity`) and the payload ``--update`` writes
(:func:`baseline_payload`, :func:`write_baseline`)."""

from __future__ import annotations

import platform
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from trajbench.core.errors import ConfigError, DataError
from trajbench.core.io import read_json
from trajbench.eval import provenance
from trajbench.harness.baseline_check import check_baseline
from trajbench.harness.regress.compare import unfailable
from trajbench.harness.regress.config import (
    BASELINE_FORMAT,
    DEFAULT_TOLERANCE,
    UPDATE_COMMAND,
    RegressConfig,
    regress_training,
)
from trajbench.harness.regress.measurement import Measurement
from trajbench.harness.regress.spread import seed_mean, spread_tolerance
from trajbench.schema import atomic_write_json
from trajllm.presets import identity_options


def load_baseline(path: Path) -> dict[str, Any]:
    """The baseline file, format :data:`BASELINE_FORMAT`; a missing file is a
    :class:`ConfigError` with the ``--update`` command that creates it."""
    if not path.is_file():
        raise ConfigError(
            f"regression baseline {path} not found; create it with "
            f"{UPDATE_COMMAND.format(path=path)}"
        )
    data = read_json(path, "regression baseline")
    if not isinstance(data, dict):
        raise DataError(f"{path}: not a trajbench regression baseline (a JSON object)")
    if data.get("format") != BASELINE_FORMAT or not isinstance(data.get("metrics"), dict):
        raise DataError(
            f"{path}: not a trajbench regression baseline (format {BASELINE_FORMAT} with 'metrics')"
        )
    check_baseline(
        data, path, RegressConfig().to_dict(), regress_training().to_dict(), RegressConfig.from_dict
    )
    return data


def model_identity(config: RegressConfig) -> dict[str, Any]:
    """The Traj-LLM model options in effect beyond the preset's base
    (:func:`trajllm.config.identity_options`: the preset's own and the stored ones)."""
    return identity_options(config.preset, dict(config.training.model_options))


def check_model_identity(config: RegressConfig, baseline: Mapping[str, Any], path: Path) -> None:
    """ConfigError unless the baseline was recorded with the model this code trains:
    its ``model_options_in_effect`` (``{}`` in a file written before the key existed,
    all of which trained the preset's base) equals :func:`model_identity`. A preset that
    turned an option on would otherwise be compared with numbers of another model."""
    recorded = dict(baseline.get("model_options_in_effect") or {})
    current = model_identity(config)
    if recorded != current:
        raise ConfigError(
            f"{path}: recorded with Traj-LLM options {recorded or 'none'} beyond preset "
            f"{config.preset}'s base, but this code trains {current or 'none'} (a preset "
            f"default or --model-option changed); re-record it with "
            f"`{UPDATE_COMMAND.format(path=path)}` and commit it"
        )


def baseline_payload(
    config: RegressConfig, measurement: Measurement, previous: Mapping[str, Any] | None
) -> dict[str, Any]:
    """The JSON written by ``--update``: config, the floor tolerance (kept from the
    previous file), the measured spread (:func:`spread_tolerance` over the config's
    ``spread_seeds``, which ``measurement.per_seed`` must hold), the metrics (Traj-LLM's:
    the mean over ``seeds``), every spread seed's values, and where they came from."""
    tolerance = (
        dict(previous.get("tolerance", DEFAULT_TOLERANCE)) if previous else dict(DEFAULT_TOLERANCE)
    )
    absent = [s for s in config.spread_seeds if s not in measurement.per_seed]
    if absent:
        raise ConfigError(
            f"regression baseline: no measurement for the spread seeds {absent} "
            f"(measure with seeds={list(config.spread_seeds)})"
        )
    mean = seed_mean(measurement.per_seed, list(config.seeds))
    off = [n for n, v in mean.items() if measurement.metrics.get(n) != v]
    if off:
        raise DataError(
            f"regression baseline: {off} are not the mean over the seeds {config.seeds}"
        )
    spread = spread_tolerance(measurement.per_seed, config.spread_seeds, len(config.seeds))
    stuck = unfailable(measurement.metrics, tolerance)
    if stuck:
        raise ConfigError(
            f"regression baseline: {stuck} sit within their tolerance of 1.0 and could never "
            "fail; change the settings or leave them out of the check (trajbench/harness/regress/config.py)"
        )
    return {
        "format": BASELINE_FORMAT,
        "description": "Metric regression baseline of `trajbench regress`: tiny Traj-LLM "
        "trained with each of config.seeds (its metrics: the mean over them) and the "
        "baselines, on fixed seeded synthetic data. Lower is better for every metric; a "
        "metric regresses when measured > baseline + allowed, allowed = abs + rel * "
        "|baseline| (tolerance, by kind: distance in metres, rate as a fraction), for "
        "Traj-LLM at least spread.allowed = z * sd * sqrt(2 / n), sd the seed-to-seed "
        "standard deviation over spread.seeds (trained at --update), n = len(config.seeds).",
        "config": config.to_dict(),
        "model_options_in_effect": model_identity(config),
        "tolerance": tolerance,
        "spread": spread,
        "data_fingerprint": measurement.data_fingerprint,
        "metrics": dict(sorted(measurement.metrics.items())),
        "per_seed": {
            str(s): dict(sorted(measurement.per_seed[s].items())) for s in config.spread_seeds
        },
        "produced_by": {
            "command": UPDATE_COMMAND.format(path="leaderboards/regression.json"),
            "commit": provenance.git_commit(),
            "date": provenance.utc_now(),
            "seconds": round(measurement.seconds, 1),
            "torch": torch.__version__,
            "python": platform.python_version(),
            "platform": platform.platform(),
            "threads": config.threads,
            **measurement.details,
        },
    }


def write_baseline(path: Path, payload: Mapping[str, Any]) -> None:
    atomic_write_json(path, payload)
