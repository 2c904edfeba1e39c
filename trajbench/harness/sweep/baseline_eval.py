"""The non-learned baselines of a sweep: which ones, evaluated on the reported split with
the runs' caps through the models' evaluation loop, cached per split and data key."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console

from trajbench import baselines, report
from trajbench.core.errors import ConfigError
from trajbench.eval import evaluation
from trajbench.harness.options import MAX_AGENTS, MAX_LANES
from trajbench.harness.sweep.runs import has_scenes, pick_metrics
from trajbench.harness.sweep.settings import LEARNED_BASELINES, METRICS, SweepSettings
from trajbench.schema import atomic_write_json


def default_baselines() -> tuple[str, ...]:
    """Every registered baseline (``baselines.BASELINES``) except the learned ones,
    which are trained as runs (``LEARNED_BASELINES``)."""
    registry = getattr(baselines, "BASELINES", None)
    if not isinstance(registry, Mapping) or not registry:
        raise ConfigError("the baselines package lists no baselines; name them with --baselines")
    return tuple(str(n) for n in registry if n not in LEARNED_BASELINES)


def _check_baselines(names: Sequence[str]) -> None:
    """Fail before training when a named baseline is not registered."""
    registry = getattr(baselines, "BASELINES", None)
    if isinstance(registry, Mapping):
        unknown = [
            n
            for n in names
            if (n not in registry and getattr(baselines, "plugin_baseline", _none)(n) is None)
            or n in LEARNED_BASELINES
        ]
        if unknown:
            known = sorted(n for n in registry if n not in LEARNED_BASELINES)
            raise ConfigError(f"unknown baselines {unknown}; known: {', '.join(known)}")


def _none(_: str) -> None:
    return None


def is_oracle(name: str, predictor: Any) -> bool:
    """A baseline that reads the ground truth (``baselines.ORACLES`` or its own flag)."""
    return name in getattr(baselines, "ORACLES", ()) or bool(getattr(predictor, "oracle", False))


def evaluate_predictor(
    predictor: Any,
    shards: Path,
    split: str,
    k: int,
    batch_size: int = 64,
    max_agents: int = MAX_AGENTS,
    max_lanes: int = MAX_LANES,
) -> dict[str, float]:
    """K-mode metrics of a predictor over a whole split, keyed by :data:`METRICS` names
    (``minADE``, ``minFDE``, ``MR_endpoint``, ``MR_nuscenes``, ``brier_minFDE``).

    A thin view of :func:`trajbench.eval.evaluation.evaluate_predictor` (the one loop shared
    with the models) for callers that want the K values only; pass the caps the models
    were given."""
    result = evaluation.evaluate_predictor(
        predictor,
        Path(shards),
        split,
        k,
        max_agents=max_agents,
        max_lanes=max_lanes,
        batch_size=batch_size,
        offroad=False,
    )
    return {name: float(result.metrics[f"{name}_{k}"]) for name in METRICS}


@dataclass
class BaselineResult:
    """A baseline on the reported split: ``metrics`` as :class:`RunResult`'s,
    ``per_sample`` the cached per-sample parquet (one deterministic row per sample)."""

    name: str
    label: str
    k: int
    metrics: dict[str, float]
    oracle: bool
    per_sample: str | None = None


def sweep_caps(settings: Any) -> tuple[int, int]:
    """(max_agents, max_lanes) every run of the sweep trains and evaluates with
    (``settings.training`` when the settings hold training options, else the settings)."""
    source = getattr(settings, "training", None) or settings
    return int(source.max_agents), int(source.max_lanes)


def evaluate_baselines(
    names: Sequence[str],
    settings: SweepSettings,
    console: Console | None = None,
    split: str | None = None,
) -> list[BaselineResult]:
    """Each named baseline on ``split`` (default ``settings.val_split``) for every K, with
    the sweep's caps (the models' caps), through the same evaluation loop as the models.

    Cached under ``OUT/baselines/<split>/<name>-k<K>.json`` (+ ``.per_sample.parquet``);
    the cache is used only when its data key (manifest fingerprint and caps) matches."""
    split = str(split or settings.val_split)
    max_agents, max_lanes = sweep_caps(settings)
    data_key = _data_key(Path(settings.shards), max_agents, max_lanes)
    out: list[BaselineResult] = []
    for name in names:
        predictor = baselines.get_baseline(name)
        label = str(getattr(predictor, "name", name))
        oracle = is_oracle(name, predictor)
        for k in settings.ks:
            path = (
                Path(settings.out)
                / "baselines"
                / split
                / f"{report.safe_file_name(name)}-k{k}.json"
            )
            per_sample = path.with_suffix(".per_sample.parquet")
            cached = json.loads(path.read_text()) if path.is_file() else None
            if cached and cached.get("data") == data_key and has_scenes(per_sample):
                metrics = {m: float(v) for m, v in cached["metrics"].items()}
            else:
                if console and settings.progress:
                    console.print(f"baseline {label} (K={k}) on {split}")
                result = evaluation.evaluate_predictor(
                    predictor,
                    Path(settings.shards),
                    split,
                    k,
                    max_agents=max_agents,
                    max_lanes=max_lanes,
                )
                metrics = pick_metrics({**result.metrics, **result.offroad}, k, f"baseline {label}")
                evaluation.write_parquet(result.per_sample, per_sample)
                atomic_write_json(
                    path,
                    {
                        "name": name,
                        "label": label,
                        "k": k,
                        "oracle": oracle,
                        "data": data_key,
                        "caps": {"max_agents": max_agents, "max_lanes": max_lanes},
                        "metrics": metrics,
                        "per_sample_file": per_sample.name,
                    },
                )
            out.append(BaselineResult(name, label, k, metrics, oracle, str(per_sample)))
    return out


def _data_key(shards: Path, max_agents: int, max_lanes: int) -> str:
    """Identifies what a baseline saw: the manifest's fingerprint (else the manifest's
    hash) and the caps on agents and lane segments per sample."""
    manifest = (shards / "manifest.json").read_bytes()
    fingerprint = json.loads(manifest).get("fingerprint")
    data = str(fingerprint) if fingerprint else hashlib.sha256(manifest).hexdigest()
    return f"{data}|agents={max_agents}|lanes={max_lanes}"
