"""Traj-LLM: the four modules composed, with the ablation switches of Table IV.

    h~, f~ = SparseContextEncoder(batch)                    g = [h~, f~]
    s      = MLP(LM_LoRA(Linear(g)))       (variant no_llm: s = g; no_lora: no adapter)
             only the target's row s_target = s[:, 0] is read, and only it is computed
             (InteractionModule.forward; the all-token reference is forward_reference)
    p, M'  = LaneAwareModule(s_target, f~) (variant no_lane: absent, M' empty)
    mu, b, pi = LaplaceDecoder(g_target, s_target, M')
    mu    <- mu + c                 (option trajectory_anchor: c the target's constant-
                                     velocity extrapolation, trajbench.interface.kinematics)
    pi    <- pi - beta * d          (option mode_prior, trajllm.mode_prior)

``forward`` returns a :class:`TrajLLMOutput`; ``loss`` the dict of terms
(see :mod:`trajllm.losses`); ``predict`` the shared :class:`Prediction`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from trajbench.core.errors import ConfigError
from trajbench.data import Batch
from trajbench.interface import Prediction
from trajbench.interface.kinematics import constant_velocity_path
from trajllm.config import TrajLLMConfig
from trajllm.decoder import LaplaceDecoder
from trajllm.encoder import SparseContextEncoder
from trajllm.lane import LaneAwareModule
from trajllm.llm import InteractionModule
from trajllm.llm import backbone_label as _backbone_label
from trajllm.losses import lane_loss, regression_and_classification
from trajllm.mode_prior import ConstantVelocityPrior


@dataclass
class TrajLLMOutput:
    loc: torch.Tensor  # [B, K, F, 2] Laplace locations (the trajectories)
    scale: torch.Tensor  # [B, K, F, 2] Laplace scales, > 0
    mode_logits: torch.Tensor  # [B, K]
    lane_logits: torch.Tensor | None  # [B, F, L]; padded lanes hold -1e9
    candidate_index: torch.Tensor | None = None  # [B, F, c] top-c lane indices per step
    candidate_prob: torch.Tensor | None = None  # [B, F, c]

    @property
    def probabilities(self) -> torch.Tensor:
        return self.mode_logits.softmax(-1)


class TrajLLM(nn.Module):
    """The model; ``config.variant`` selects full / no_llm / no_lora / no_lane."""

    def __init__(self, config: TrajLLMConfig) -> None:
        super().__init__()
        config.validate()
        self.config = config
        self.name = config.name
        self.encoder = SparseContextEncoder(
            config.hidden,
            config.num_heads,
            config.encoder_layers,
            config.num_agent_types,
            config.dropout,
        )
        self.interaction: InteractionModule | None = (
            InteractionModule(config, use_lora=config.uses_lora) if config.uses_llm else None
        )
        self.lane: LaneAwareModule | None = LaneAwareModule(config) if config.uses_lane else None
        self.decoder = LaplaceDecoder(config)
        # built only when used, so checkpoints without the option keep their keys
        self.mode_prior: ConstantVelocityPrior | None = (
            ConstantVelocityPrior() if config.mode_prior == "constant_velocity" else None
        )

    def encode(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sparse context joint encoding of ``batch``: agent tokens h [B, N, D], lane
        tokens f [B, L, D] and their concatenation g = [h; f] [B, N + L, D]."""
        h, f = self.encoder(
            batch.agent_history,
            batch.agent_history_mask,
            batch.agent_mask,
            batch.agent_type,
            batch.lane_points,
            batch.lane_point_mask,
            batch.lane_mask,
            batch.lane_is_connector,
            batch.lane_has_predecessor,
        )
        return h, f, torch.cat([h, f], 1)

    def forward(self, batch: Batch) -> TrajLLMOutput:
        self._check_batch(batch)
        _, f, g = self.encode(batch)
        g_target = g[:, 0]
        s_target = (
            g_target
            if self.interaction is None
            else self.interaction(g, batch.agent_mask, batch.lane_mask)
        )
        lane_logits = cand_index = cand_prob = None
        if self.lane is not None:
            lane_logits, cand_index, cand_prob, cand_mask = self.lane(s_target, f, batch.lane_mask)
            loc, scale, mode_logits = self.decoder(
                g_target, s_target, f, cand_index, cand_prob, cand_mask
            )
        else:
            loc, scale, mode_logits = self.decoder(g_target, s_target)
        if self.config.trajectory_anchor == "constant_velocity":
            path = constant_velocity_path(
                batch.target_history.to(loc.dtype), batch.target_history_mask, loc.shape[2]
            )
            loc = loc + path[:, None]
        if self.mode_prior is not None:
            mode_logits = mode_logits + self.mode_prior(
                loc, batch.target_history, batch.target_history_mask
            )
        return TrajLLMOutput(loc, scale, mode_logits, lane_logits, cand_index, cand_prob)

    def loss(self, batch: Batch, output: TrajLLMOutput | None = None) -> dict[str, torch.Tensor]:
        """``{"total", "reg", "cls", "lane"}``; total = lambda * lane + reg + cls."""
        if output is None:
            output = self(batch)
        reg, cls = regression_and_classification(
            output.loc,
            output.scale,
            output.mode_logits,
            batch.future,
            batch.future_mask,
            self.config.mode_target,
            self.config.mode_temperature,
        )
        if output.lane_logits is not None:
            lane = lane_loss(output.lane_logits, batch.lane_label, batch.lane_mask)
        else:
            lane = reg.new_zeros(())
        total = self.config.lane_loss_weight * lane + reg + cls
        return {"total": total, "reg": reg.detach(), "cls": cls.detach(), "lane": lane.detach()}

    @torch.no_grad()
    def predict(self, batch: Batch, num_modes: int | None = None) -> Prediction:
        """Trajectories = Laplace locations, probabilities = softmax(mode_logits).

        Runs in eval mode (restoring the previous mode). With ``num_modes`` < K the most
        probable modes are kept and their probabilities renormalised.
        """
        k = self.config.num_modes
        if num_modes is not None and not 1 <= num_modes <= k:
            raise ConfigError(f"{self.name} was built for K={k} modes; cannot predict {num_modes}")
        was_training = self.training
        self.eval()
        try:
            output = self(batch)
        finally:
            self.train(was_training)
        trajectories, probabilities = output.loc, output.probabilities
        if num_modes is not None and num_modes < k:
            probabilities, index = probabilities.topk(num_modes, dim=-1)
            trajectories = torch.gather(
                trajectories, 1, index[..., None, None].expand(-1, -1, *trajectories.shape[2:])
            )
            probabilities = probabilities / probabilities.sum(-1, keepdim=True)
        return Prediction(trajectories=trajectories.float(), probabilities=probabilities.float())

    def _check_batch(self, batch: Batch) -> None:
        h, f = batch.agent_history.shape[2], batch.future.shape[1]
        if h != self.config.history_steps or f != self.config.future_steps:
            raise ConfigError(
                f"batch has {h} history / {f} future steps but {self.name} was configured for "
                f"{self.config.history_steps} / {self.config.future_steps}"
            )


def build_model(config: TrajLLMConfig) -> TrajLLM:
    """Build with the config's seed (same seed -> same initial weights)."""
    state = torch.random.get_rng_state()
    torch.manual_seed(config.seed)
    try:
        return TrajLLM(config)
    finally:
        torch.random.set_rng_state(state)


def count_trainable_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def backbone_label(config: TrajLLMConfig) -> str:
    """Which backbone weights the model carries (``no_llm`` has none)."""
    if not config.uses_llm:
        return "none (w/o LLM)"
    return _backbone_label(config)
