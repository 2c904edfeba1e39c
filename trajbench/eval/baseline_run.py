"""A non-learned baseline evaluated into the files a trained run's evaluation writes.

:func:`evaluate_baseline` runs a registered baseline (``baselines.BASELINES``) over one
split through :func:`trajbench.eval.evaluation.evaluate_predictor`, the loop the trained
models use, and writes ``predictions_<split>.parquet``, ``per_sample_<split>.parquet``
and (last) ``metrics_<split>.json`` into an output folder with
:func:`trajbench.eval.evaluation.write_run_outputs`, so ``trajbench export`` and the
tables read a baseline exactly as they read a run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torch import nn

from trajbench import baselines, schema
from trajbench.core.errors import ConfigError, DataError
from trajbench.eval import evaluation


def evaluate_baseline(
    name: str,
    shards: Path | str,
    split: str,
    out_dir: Path | str,
    k: int,
    *,
    max_agents: int = schema.MAX_AGENTS,
    max_lanes: int = schema.MAX_LANES,
    batch_size: int = 64,
    device: str = "cpu",
) -> dict[str, Any]:
    """Evaluate baseline ``name`` with K = ``k`` modes on ``shards``/``split`` (caps
    ``max_agents`` / ``max_lanes``); write the three files into ``out_dir`` and return
    the ``metrics_<split>.json`` content. A learned baseline (an ``nn.Module``) is
    refused: train it as a run and evaluate the run."""
    root = Path(shards)
    if not (root / "manifest.json").is_file():
        raise DataError(f"shard folder {root} has no manifest.json")
    available = evaluation.available_splits(schema.read_manifest(root), root)
    if split not in available:
        raise ConfigError(f"{root}: no split {split!r}; the manifest lists {available}")
    if baselines.BASELINES.get(name) is baselines.build_learned_baseline:
        raise ConfigError(f"baseline {name!r} is learned: train it as a run, then evaluate the run")
    predictor = baselines.get_baseline(name)
    if isinstance(predictor, nn.Module):
        raise ConfigError(f"baseline {name!r} is learned: train it as a run, then evaluate the run")
    result = evaluation.evaluate_predictor(
        predictor,
        root,
        split,
        k,
        max_agents=max_agents,
        max_lanes=max_lanes,
        batch_size=batch_size,
        device=device,
    )
    target = Path(out_dir)
    output = evaluation.run_outputs(
        result,
        root,
        target,
        {
            "model": name,
            "baseline": str(getattr(predictor, "name", name)),
            "oracle": name in baselines.ORACLES or bool(getattr(predictor, "oracle", False)),
        },
    )
    target.mkdir(parents=True, exist_ok=True)
    evaluation.write_run_outputs(target, result, output)
    return output
