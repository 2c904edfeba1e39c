"""Validation of a regression baseline file before anything is trained (``trajbench regress``).

Every metric is a finite number, every tolerance and spread a finite number >= 0, and
the stored config has the types and ranges of :class:`~trajbench.harness.regress.RegressConfig`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from trajbench.core.errors import DataError


def _finite_number(value: Any) -> bool:
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


def _check_types(values: Mapping[str, Any], defaults: Mapping[str, Any], where: str) -> None:
    """Each value has its default's type: integers, finite numbers, text, true/false,
    lists of integers or of text (a ``None`` default takes anything)."""
    for key, value in values.items():
        default = defaults.get(key)
        if default is None or key == "training":
            continue
        if isinstance(default, bool):
            fine = isinstance(value, bool)
        elif isinstance(default, int):
            fine = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, float):
            fine = _finite_number(value)
        elif isinstance(default, str):
            fine = isinstance(value, str)
        elif isinstance(default, (list, tuple)):
            kinds = {type(v) for v in default} or {str}
            fine = isinstance(value, list) and all(type(v) in kinds for v in value)
        elif isinstance(default, dict):
            fine = isinstance(value, dict)
        else:
            fine = True
        if not fine:
            raise DataError(
                f"{where}.{key} must be like {default!r} ({type(default).__name__}), got {value!r}"
            )


def check_baseline(
    data: Mapping[str, Any],
    path: Path,
    config_defaults: Mapping[str, Any],
    training_defaults: Mapping[str, Any],
    make_config: Callable[[Mapping[str, Any]], Any],
) -> None:
    """Validate a baseline before anything is trained: every metric a finite number,
    tolerances and spreads finite numbers >= 0, the config's values of the right types
    and ranges (a NaN metric would compare as "ok" for ever). ``config_defaults`` /
    ``training_defaults`` give each config key's type; ``make_config`` builds the config."""
    for name, value in data["metrics"].items():
        if not _finite_number(value):
            raise DataError(f"{path}: metrics[{name!r}] must be a finite number, got {value!r}")
    tolerance = data.get("tolerance", {})
    if not isinstance(tolerance, dict):
        raise DataError(f"{path}: tolerance must be an object by metric kind")
    for kind, limits in tolerance.items():
        if not isinstance(limits, dict) or set(limits) != {"abs", "rel"}:
            raise DataError(f"{path}: tolerance[{kind!r}] must be {{'abs': a, 'rel': r}}")
        for key, value in limits.items():
            if not _finite_number(value) or value < 0:
                raise DataError(
                    f"{path}: tolerance[{kind!r}][{key!r}] must be a finite number >= 0, got {value!r}"
                )
    spread = data.get("spread") or {}
    allowed = spread.get("allowed", {}) if isinstance(spread, dict) else None
    if not isinstance(allowed, dict):
        raise DataError(f"{path}: spread.allowed must be an object of metric -> allowance")
    for name, value in allowed.items():
        if not _finite_number(value) or value < 0:
            raise DataError(
                f"{path}: spread.allowed[{name!r}] must be a finite number >= 0, got {value!r}"
            )
    config = data.get("config", {})
    if not isinstance(config, dict):
        raise DataError(f"{path}: config must be an object")
    _check_types(config, config_defaults, f"{path}: config")
    training = config.get("training", {})
    if not isinstance(training, dict):
        raise DataError(f"{path}: config.training must be an object")
    _check_types(training, training_defaults, f"{path}: config.training")
    for key in ("scenes", "k"):
        if key in config and config[key] < 1:
            raise DataError(f"{path}: config.{key} must be >= 1, got {config[key]!r}")
    for key in ("seeds", "spread_seeds"):
        if any(v < 0 for v in config.get(key, [])):
            raise DataError(f"{path}: config.{key} must be seeds >= 0, got {config[key]!r}")
    if config.get("synth_seed", 0) < 0:
        raise DataError(f"{path}: config.synth_seed must be >= 0")
    if "fraction" in config and not 0.0 < config["fraction"] <= 1.0:
        raise DataError(f"{path}: config.fraction must be in (0, 1], got {config['fraction']!r}")
    try:
        make_config(config)
    except (TypeError, ValueError, KeyError, AttributeError) as error:
        raise DataError(f"{path}: config does not make a regression config ({error})") from None
