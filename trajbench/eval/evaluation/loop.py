"""The evaluation loop: :func:`evaluate_predictor` (a shard folder's split with given
caps) and :func:`evaluate_dataset` (an already built dataset) give an :class:`EvalResult`,
the dataset metrics and the per-sample table whose column means are those metrics."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from trajbench.core.arrays import NDArrayAny
from trajbench.core.errors import ConfigError, DataError
from trajbench.data import ShardDataset
from trajbench.eval.evaluation.offroad import offroad_summary
from trajbench.eval.evaluation.predict import global_trajectories, predict_dataset, targets
from trajbench.eval.split_metrics import has_ground_truth, split_metrics


@dataclass
class EvalResult:
    """What one evaluation gives.

    ``metrics``: dataset means of :func:`~trajbench.eval.split_metrics.split_metrics`
    (``{name}_{k}``, k in ``ks``). ``per_sample``: one row per sample (``sample_id``),
    the same columns plus ``location``, ``scene_name`` and, when maps exist, ``offroad`` /
    ``gt_offroad``.
    ``offroad``: the summary of :func:`offroad_summary`. ``trajectories`` [N, K, F, 2]
    (batch frame) and ``probabilities`` [N, K] as predicted (not re-ranked).
    """

    split: str
    k: int
    ks: tuple[int, ...]
    max_agents: int
    max_lanes: int
    metrics: dict[str, float]
    per_sample: pd.DataFrame
    offroad: dict[str, Any]
    trajectories: NDArrayAny = field(repr=False)
    probabilities: NDArrayAny = field(repr=False)
    dataset: ShardDataset = field(repr=False)

    @property
    def num_samples(self) -> int:
        return int(len(self.per_sample))


def evaluate_dataset(
    predictor: Any,
    dataset: ShardDataset,
    k: int,
    batch_size: int = 64,
    device: torch.device | str = "cpu",
    offroad: bool = True,
) -> EvalResult:
    """The loop on an already built dataset (its caps are the evaluation's caps)."""
    if int(k) < 1:
        raise ConfigError(f"k must be >= 1, got {k}")
    traj, prob = predict_dataset(predictor, dataset, int(k), batch_size, device)
    future, mask = targets(dataset)
    ks = tuple(sorted({1, int(k)}))
    per_sample, note = split_metrics(traj, prob, future, mask, ks, dataset.grid)
    # the dataset value is the plain mean of the per-sample one (= compute_metrics)
    metrics = {n: float(np.mean(v)) for n, v in per_sample.items()}
    columns: dict[str, Any] = {
        "location": [str(s["location"]) for s in dataset.samples],
        "scene_name": [str(s["scene_name"]) for s in dataset.samples],
    }
    columns.update(per_sample)
    summary: dict[str, Any] = {}
    if offroad:
        summary, predicted, floor = offroad_summary(
            dataset.root, dataset, global_trajectories(dataset, traj)
        )
        if predicted is not None and floor is not None:
            columns["offroad"] = predicted
            columns.update({"gt_offroad": floor} if has_ground_truth(mask) else {})
    if note:  # a split without ground truth has no off-road floor either
        keep = has_ground_truth(mask)
        summary = {n: v for n, v in summary.items() if keep or "floor" not in n}
        summary["metrics_note"] = note
    index = pd.Index([str(s["sample_id"]) for s in dataset.samples], name="sample_id")
    if index.has_duplicates:
        dup = index[index.duplicated()][0]
        raise DataError(f"{dataset.root}/{dataset.split}: sample {dup!r} appears more than once")
    return EvalResult(
        split=dataset.split,
        k=int(k),
        ks=ks,
        max_agents=dataset.max_agents,
        max_lanes=dataset.max_lanes,
        metrics=metrics,
        per_sample=pd.DataFrame(columns, index=index),
        offroad=summary,
        trajectories=traj,
        probabilities=prob,
        dataset=dataset,
    )


def evaluate_predictor(
    predictor: Any,
    shards: Path | str,
    split: str,
    k: int,
    *,
    max_agents: int,
    max_lanes: int,
    batch_size: int = 64,
    device: torch.device | str = "cpu",
    offroad: bool = True,
) -> EvalResult:
    """Evaluate ``predictor`` on ``shards``/``split`` with K modes and the given caps
    (``max_agents`` agents incl. the target and ``max_lanes`` lane segments per sample,
    nearest first: pass the same caps to every predictor of one table)."""
    if max_agents < 1 or max_lanes < 1:
        raise ConfigError(f"max_agents and max_lanes must be >= 1, got {max_agents}, {max_lanes}")
    dataset = ShardDataset(Path(shards), split, max_agents, max_lanes)
    return evaluate_dataset(predictor, dataset, k, batch_size, device, offroad)
