"""The one small interface shared by Traj-LLM, its ablations and every baseline.

A predictor takes a :class:`trajbench.data.Batch` and returns a :class:`Prediction`:
``trajectories`` [B, K, F, 2] in the batch's (agent or translate) frame and
``probabilities`` [B, K] summing to 1 over K. The harness treats all predictors alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch

from trajbench.data import Batch


@dataclass
class Prediction:
    trajectories: torch.Tensor  # [B, K, F, 2]
    probabilities: torch.Tensor  # [B, K]

    @property
    def num_modes(self) -> int:
        return int(self.trajectories.shape[1])


@runtime_checkable
class Predictor(Protocol):
    """Anything that maps a batch to K trajectories with probabilities."""

    name: str

    def predict(self, batch: Batch, num_modes: int) -> Prediction: ...
