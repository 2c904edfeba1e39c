"""An MLP on the target's history: K trajectories and their probabilities.

The whole contract of a plug-in model: ``build(k)`` returns an ``nn.Module`` with
``loss(batch)`` (a dict with ``"total"``) and ``predict(batch, k)`` (a ``Prediction``).
Loss, winner takes all: err_k = masked mean over the F steps of ||y^_k - y||;
total = min_k err_k (batch mean) + cross-entropy(logits, argmin_k err_k).
"""

import torch
from torch import nn
from torch.nn import functional as F

from trajbench.data import Batch
from trajbench.interface import Prediction

HISTORY, FUTURE = 5, 12  # nuScenes: 2 s of history (current step included), 6 s of future


class HistoryMLP(nn.Module):
    name = "history MLP (plug-in)"

    def __init__(self, k: int, hidden: int = 64) -> None:
        super().__init__()
        self.k = k
        self.body = nn.Sequential(nn.Linear(HISTORY * 3, hidden), nn.ReLU())
        self.paths = nn.Linear(hidden, k * FUTURE * 2)
        self.logits = nn.Linear(hidden, k)

    def forward(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        history = batch.agent_history[:, 0] / 10.0  # the target, agent frame, [B, H, 2]
        mask = batch.agent_history_mask[:, 0, :, None].float()
        code = self.body(torch.cat([history * mask, mask], -1).flatten(1))
        paths = 10.0 * self.paths(code).view(-1, self.k, FUTURE, 2)
        return paths, self.logits(code)

    def loss(self, batch: Batch) -> dict[str, torch.Tensor]:
        paths, logits = self(batch)
        mask = batch.future_mask[:, None].float()
        error = (paths - batch.future[:, None]).norm(dim=-1)
        err_k = (error * mask).sum(-1) / mask.sum(-1).clamp(min=1.0)
        best = err_k.argmin(1)
        reg = err_k.gather(1, best[:, None]).mean()
        cls = F.cross_entropy(logits, best)
        return {"total": reg + cls, "reg": reg, "cls": cls}

    def predict(self, batch: Batch, k: int) -> Prediction:
        paths, logits = self(batch)
        order = logits.argsort(1, descending=True)[:, :k]
        chosen = paths.gather(1, order[:, :, None, None].expand(-1, -1, FUTURE, 2))
        return Prediction(chosen, logits.softmax(1).gather(1, order))


def build(k: int) -> nn.Module:
    """The factory: ``--model plugin_model.model:build``."""
    return HistoryMLP(k)
