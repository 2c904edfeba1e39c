"""A small learned baseline: an LSTM encoder-decoder on the target's history only.

No map, no neighbours, no language model: it shows what the history alone buys.

- Input per history step (agent frame, scaled by ``position_scale``): position (x, y),
  displacement from the previous valid step (dx, dy; 0 when either point is missing)
  and the validity flag. Missing steps are zero.
- Encoder: Linear(5 -> hidden) + ReLU, then an LSTM over the H steps; the last hidden
  state h is the history code.
- Decoder: for each of the K modes, a learned mode embedding e_k; the LSTM decoder's
  initial state is tanh(W [h; e_k]) and its input at every one of the F steps is
  [h; e_k]; a linear head gives the step displacement, and positions are the running
  sum of displacements (times ``position_scale``), so every mode starts at p0 = (0, 0).
  With ``trajectory_anchor`` (model ``lstm_cv``, the control for Traj-LLM's option of the
  same name) the positions are c_t + that sum, c the target's constant-velocity path
  (:mod:`trajbench.interface.kinematics`): the LSTM learns the departures from constant velocity.
- Mode logits: an MLP on [h; e_k]; probabilities = softmax over K.
- Loss (winner takes all): err_k = sum_t m_t ||y^_kt - y_t|| / sum_t m_t (the masked
  ADE of mode k); k* = argmin_k err_k; reg = mean over the batch of err_{k*};
  cls = cross-entropy(logits, k*); total = reg + cls_weight * cls.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from trajbench import schema
from trajbench.core.errors import ConfigError
from trajbench.data import Batch
from trajbench.interface import Prediction
from trajbench.interface.kinematics import constant_velocity_path


class LSTMEncoderDecoder(nn.Module):
    """History-only LSTM encoder-decoder with K modes (see module docstring)."""

    name = "lstm encoder-decoder"

    def __init__(
        self,
        num_modes: int,
        hidden: int = 64,
        future_steps: int = schema.FUTURE_STEPS,
        position_scale: float = 10.0,
        cls_weight: float = 1.0,
        trajectory_anchor: bool = False,
    ) -> None:
        super().__init__()
        if num_modes < 1:
            raise ConfigError(f"lstm baseline: num_modes must be >= 1, got {num_modes}")
        if hidden < 1 or future_steps < 1 or position_scale <= 0:
            raise ConfigError("lstm baseline: hidden, future_steps and position_scale must be > 0")
        self.num_modes = num_modes
        self.hidden = hidden
        self.future_steps = future_steps
        self.position_scale = position_scale
        self.cls_weight = cls_weight
        self.trajectory_anchor = trajectory_anchor
        if trajectory_anchor:
            self.name = "lstm encoder-decoder + constant-velocity anchor"
        self.input = nn.Linear(5, hidden)
        self.encoder = nn.LSTM(hidden, hidden, batch_first=True)
        self.mode_embedding = nn.Embedding(num_modes, hidden)
        self.init_state = nn.Linear(2 * hidden, 2 * hidden)
        self.decoder = nn.LSTM(2 * hidden, hidden, batch_first=True)
        self.step = nn.Linear(hidden, 2)
        self.score = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def _features(self, batch: Batch) -> torch.Tensor:
        history = batch.target_history.float() / self.position_scale  # [B, H, 2]
        mask = batch.target_history_mask.float()  # [B, H]
        history = history * mask[..., None]
        both = mask[:, 1:] * mask[:, :-1]
        delta = (history[:, 1:] - history[:, :-1]) * both[..., None]
        delta = torch.cat([torch.zeros_like(delta[:, :1]), delta], dim=1)
        return torch.cat([history, delta, mask[..., None]], dim=-1)  # [B, H, 5]

    def forward(self, batch: Batch) -> dict[str, torch.Tensor]:
        """{"trajectories": [B, K, F, 2] (metres, agent frame), "logits": [B, K]}."""
        features = self._features(batch)
        _, (h, _) = self.encoder(torch.relu(self.input(features)))
        code = h[-1]  # [B, hidden]
        b, k = code.shape[0], self.num_modes
        modes = self.mode_embedding.weight[None].expand(b, -1, -1)  # [B, K, hidden]
        context = torch.cat([code[:, None].expand(-1, k, -1), modes], dim=-1)  # [B, K, 2h]
        flat = context.reshape(b * k, -1)
        h0, c0 = torch.tanh(self.init_state(flat)).chunk(2, dim=-1)
        steps = flat[:, None].expand(-1, self.future_steps, -1)
        out, _ = self.decoder(steps, (h0[None].contiguous(), c0[None].contiguous()))
        displacement = self.step(out) * self.position_scale  # [B*K, F, 2]
        trajectories = displacement.cumsum(dim=1).reshape(b, k, self.future_steps, 2)
        if self.trajectory_anchor:
            path = constant_velocity_path(
                batch.target_history.float(), batch.target_history_mask, self.future_steps
            )
            trajectories = trajectories + path[:, None]
        logits = self.score(context).squeeze(-1)
        return {"trajectories": trajectories, "logits": logits}

    def loss(
        self, batch: Batch, output: dict[str, torch.Tensor] | None = None
    ) -> dict[str, torch.Tensor]:
        """{"total", "reg", "cls"}: winner-takes-all masked ADE + mode cross-entropy."""
        if output is None:
            output = self(batch)
        trajectories, logits = output["trajectories"], output["logits"]
        future = batch.future.float()
        mask = batch.future_mask.float()
        if bool((mask.sum(dim=1) == 0).any()):
            raise ValueError("lstm baseline loss: a sample has no valid future step")
        errors = torch.linalg.vector_norm(trajectories - future[:, None], dim=-1)  # [B, K, F]
        ade = (errors * mask[:, None]).sum(-1) / mask.sum(-1)[:, None]  # [B, K]
        winner = ade.detach().argmin(dim=1)
        reg = ade.gather(1, winner[:, None]).mean()
        cls = F.cross_entropy(logits, winner)
        return {"total": reg + self.cls_weight * cls, "reg": reg, "cls": cls}

    @torch.no_grad()
    def predict(self, batch: Batch, num_modes: int | None = None) -> Prediction:
        """K modes (or the ``num_modes`` most probable, renormalised), in decreasing p."""
        wanted = self.num_modes if num_modes is None else int(num_modes)
        if not 1 <= wanted <= self.num_modes:
            raise ConfigError(
                f"{self.name} was built with {self.num_modes} modes; cannot predict {wanted}"
            )
        output = self(batch)
        probabilities = torch.softmax(output["logits"], dim=-1)
        order = torch.argsort(probabilities, dim=1, descending=True, stable=True)[:, :wanted]
        top_p = probabilities.gather(1, order)
        index = order[:, :, None, None].expand(-1, -1, self.future_steps, 2)
        trajectories = output["trajectories"].gather(1, index)
        return Prediction(
            trajectories=trajectories, probabilities=top_p / top_p.sum(1, keepdim=True)
        )


def build_learned_baseline(k: int, hidden: int = 64, **kwargs: Any) -> LSTMEncoderDecoder:
    """The LSTM encoder-decoder baseline with ``k`` modes (``model="lstm"``)."""
    return LSTMEncoderDecoder(num_modes=k, hidden=hidden, **kwargs)
