"""NaN counted as a pass (11) and malformed baselines found before training (2)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from trajbench.core.errors import DataError
from trajbench.harness import regress
from trajbench.harness.sweep.runs import pick_metrics
from trajbench.harness.sweep.settings import METRICS

BASELINE = json.loads(regress.DEFAULT_BASELINE.read_text())


def _edited(tmp_path: Path, change: Any) -> Path:
    data = json.loads(json.dumps(BASELINE))
    change(data)
    path = tmp_path / "baseline.json"
    path.write_text(json.dumps(data))
    return path


def _all_nan(data: dict[str, Any]) -> None:
    data["metrics"] = {name: math.nan for name in data["metrics"]}


CASES = {
    "metrics-all-nan": (_all_nan, "must be a finite number"),
    "metric-infinite": (
        lambda d: d["metrics"].__setitem__(next(iter(d["metrics"])), math.inf),
        "finite",
    ),
    "metric-text": (lambda d: d["metrics"].__setitem__(next(iter(d["metrics"])), "0.5"), "finite"),
    "k-text": (lambda d: d["config"].__setitem__("k", "five"), "config.k"),
    "k-zero": (lambda d: d["config"].__setitem__("k", 0), "config.k must be >= 1"),
    "seed-negative": (lambda d: d["config"].__setitem__("seeds", [-1, 0, 1]), "config.seeds"),
    "tolerance-text": (lambda d: d["tolerance"]["distance"].__setitem__("abs", "0.1"), "tolerance"),
    "spread-nan": (
        lambda d: d["spread"]["allowed"].__setitem__(next(iter(d["spread"]["allowed"])), math.nan),
        "spread.allowed",
    ),
    "training-steps-text": (
        lambda d: d["config"]["training"].__setitem__("lr_schedule", 5),
        "config.training.lr_schedule",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_malformed_baseline_is_refused_before_training(case: str, tmp_path: Path) -> None:
    change, needle = CASES[case]
    path = _edited(tmp_path, change)
    with pytest.raises(DataError, match=needle) as error:
        regress.load_baseline(path)
    assert str(path) in str(error.value) and "\n" not in str(error.value)


def test_the_committed_baseline_is_valid() -> None:
    assert regress.load_baseline(regress.DEFAULT_BASELINE)["metrics"]


def test_deep_and_duplicate_json_baselines(tmp_path: Path) -> None:
    path = tmp_path / "baseline.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(DataError, match="nests too deeply"):
        regress.load_baseline(path)
    path.write_text('{"format": 2, "format": 1, "metrics": {}}')
    with pytest.raises(DataError, match="duplicate key 'format'"):
        regress.load_baseline(path)


def test_a_nan_metric_never_reaches_a_table() -> None:
    good = {f"{name}_{k}": 1.0 for name in METRICS for k in (1, 5)}
    assert pick_metrics(good, 5, "metrics_val.json")["minADE_5"] == 1.0
    for bad in (math.nan, math.inf, "1.0", None, True):
        with pytest.raises(
            DataError, match=r"metrics_val\.json: metric 'minADE_5' must be a finite number"
        ):
            pick_metrics({**good, "minADE_5": bad}, 5, "metrics_val.json")
