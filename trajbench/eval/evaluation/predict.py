"""Predicting a split and reading its ground truth: :func:`predict_dataset` runs a
predictor over a :class:`~trajbench.data.ShardDataset` in order, :func:`targets` gives the
ground-truth futures and :func:`global_trajectories` maps batch-frame trajectories to the
global frame."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from trajbench.core.arrays import NDArrayAny
from trajbench.core.errors import TrajbenchError
from trajbench.core.geometry import to_global_batch
from trajbench.data import ShardDataset


def predict_dataset(
    predictor: Any, dataset: ShardDataset, k: int, batch_size: int, device: torch.device | str
) -> tuple[NDArrayAny, NDArrayAny]:
    """``predictor.predict`` over the dataset in order: trajectories [N, K, F, 2]
    (float64, batch frame) and probabilities [N, K].

    An ``nn.Module`` is put in eval mode for the pass and left in the mode it was in;
    batches are moved to ``device``. Gradients are off."""
    module = predictor if isinstance(predictor, nn.Module) else None
    was_training = module.training if module is not None else False
    if module is not None:
        module.eval()
    trajectories, probabilities = [], []
    try:
        with torch.no_grad():
            for batch in dataset.batches(batch_size):
                prediction = predictor.predict(batch.to(device), k)
                trajectories.append(prediction.trajectories.detach().double().cpu().numpy())
                probabilities.append(prediction.probabilities.detach().double().cpu().numpy())
    finally:
        if module is not None:
            module.train(was_training)
    traj, prob = np.concatenate(trajectories), np.concatenate(probabilities)
    if traj.shape[:2] != prob.shape or traj.shape[0] != len(dataset) or traj.shape[-1] != 2:
        raise TrajbenchError(
            f"{_name(predictor)} predicted trajectories {traj.shape} / probabilities "
            f"{prob.shape} for {len(dataset)} samples; expected [N, K, F, 2] / [N, K]"
        )
    if traj.shape[1] != k:
        raise TrajbenchError(f"{_name(predictor)} predicted {traj.shape[1]} modes, asked for {k}")
    return traj, prob


def _name(predictor: Any) -> str:
    return str(getattr(predictor, "name", type(predictor).__name__))


def targets(dataset: ShardDataset) -> tuple[NDArrayAny, NDArrayAny]:
    """Ground-truth futures [N, F, 2] (float64, batch frame) and masks [N, F]."""
    future = np.stack([np.asarray(s["target_future"], np.float64) for s in dataset.samples])
    mask = np.stack([np.asarray(s["target_future_mask"], bool) for s in dataset.samples])
    return future, mask


def global_trajectories(dataset: ShardDataset, trajectories: NDArrayAny) -> NDArrayAny:
    """Batch-frame [N, M, F, 2] -> global (float64), sample i by its own frame:
    ``g_i = R(-rotation_i) @ x_i + origin_i``, all samples at once
    (:func:`trajbench.core.geometry.to_global_batch`)."""
    samples = dataset.samples
    origin = np.array([(s["origin_x"], s["origin_y"]) for s in samples], np.float64)
    rotation = np.array([s["rotation"] for s in samples], np.float64)
    return to_global_batch(trajectories, origin, rotation)
