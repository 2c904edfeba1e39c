"""Lane-aware probability learning (paper Section IV-C, Algorithm 1).

One Mamba layer, on a sequence X [M, S, D]:

    Q   = MambaBlock(IN(X))                      expansion E, state N, conv width d_conv
    Q~  = IN(Dropout(Q)) + X
    Q~' = ReLU(Q~ W0 + b0) W1 + b1               position-wise feed-forward (4 D)
    S   = IN(Dropout(Q~')) + Q~

``IN`` is instance normalisation of every token over its D features without affine
parameters (what ``nn.InstanceNorm1d`` computes when handed [M, S, D] with S read as
channels): it never mixes tokens, so padded lanes cannot leak into valid ones. The
Mamba block is :class:`mambapy.mamba.MambaBlock` (pure PyTorch parallel scan); with
``mamba_ssm`` importable and the input on CUDA, its fused selective-scan kernel is used.

Sequence and step conditioning (design choice, see ``TrajLLMConfig.lane_scan``):

- ``concat`` (default, every preset): ``F_l = [s_target ; f~_l]`` (feature concatenation,
  width 2D), one Mamba sequence over the L lanes per sample, and the scoring MLP gives F
  logits per lane: ``p_{l,t} = softmax_l(MLP(S_l)_t)``. It reads Algorithm 1's shapes
  literally (input (B, L, D), no time axis) and is the only reading whose size matches
  the paper's Table III (w/o Lane removes 2.71M parameters; Mamba layers at width 2D
  hold about 2.9M, at width D about 0.75M).
- ``per_step``: for each future step t, ``X_t = [s_target + e_t, f~_1, ..., f~_L]``
  with a learned step embedding e_t; the scan is causal, so each lane token is read
  after the step-conditioned target token. Scores come from lane positions of S_t.
  F times the compute and memory of the others.
- ``shared``: one ``X = [s_target, f~_1, ..., f~_L]``;
  the score of lane l at step t is ``MLP(S_l + e_t)``.

Valid lanes are packed to the front (in their given order, nearest first from the
converters) before the scan, so padding never precedes a valid lane in the causal
scan. Scores: ``p_{l,t} = softmax_l(MLP(S_l))`` over valid lanes; invalid lanes get
the logit ``MASKED_LOGIT`` = -1e9 (a sample without lanes yields a uniform, finite row).
Top-c candidates per step are returned with their probabilities.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint

from trajllm.config import TrajLLMConfig
from trajllm.encoder import MLP

MASKED_LOGIT = -1e9  # logit of a padded lane: softmax weight exactly 0, sums stay finite


def instance_norm(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """Normalise every token over its feature dimension (no affine parameters)."""
    return F.layer_norm(x, (x.shape[-1],), eps=eps)


def _mamba_ssm_available() -> bool:
    try:
        import mamba_ssm.ops.selective_scan_interface  # noqa: F401
    except Exception:  # mamba_ssm absent or built for another CUDA: use mambapy
        return False
    return True


class MambaLayer(nn.Module):
    """Algorithm 1, lines 1-14: Mamba block, dropout, residuals, feed-forward, IN."""

    def __init__(self, hidden: int, expand: int, state: int, conv: int, dropout: float) -> None:
        super().__init__()
        from mambapy.mamba import MambaBlock, MambaConfig

        self.mamba_config = MambaConfig(
            d_model=hidden, n_layers=1, d_state=state, expand_factor=expand, d_conv=conv
        )
        self.block = MambaBlock(self.mamba_config)
        self._cuda_kernel = _mamba_ssm_available()
        self.drop = nn.Dropout(dropout)
        self.ffn = nn.Sequential(
            nn.Linear(hidden, 4 * hidden), nn.ReLU(inplace=True), nn.Linear(4 * hidden, hidden)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        use_cuda = self._cuda_kernel and x.is_cuda and x.dtype == torch.float32
        if use_cuda != self.block.config.use_cuda:
            self.block.config.use_cuda = use_cuda
            if use_cuda:
                from mamba_ssm.ops.selective_scan_interface import selective_scan_fn

                self.block.selective_scan_cuda = selective_scan_fn
        q = self.block(instance_norm(x))
        q_res = instance_norm(self.drop(q)) + x
        return instance_norm(self.drop(self.ffn(q_res))) + q_res


def pack_valid(mask: torch.Tensor) -> torch.Tensor:
    """Stable permutation [B, L] putting valid entries first in their original order."""
    key = (~mask).to(torch.int64) * mask.shape[1] + torch.arange(mask.shape[1], device=mask.device)
    return torch.argsort(key, dim=1)


class LaneAwareModule(nn.Module):
    """s_target [B, D], lanes f~ [B, L, D] -> lane logits [B, F, L] and top-c candidates."""

    def __init__(self, config: TrajLLMConfig) -> None:
        super().__init__()
        d = config.hidden
        self.future_steps = config.future_steps
        self.top_c = config.top_c
        self.scan = config.lane_scan
        self.checkpoint = config.lane_checkpoint
        width = 2 * d if self.scan == "concat" else d
        # every parameter is used in every forward (DDP needs no find_unused_parameters)
        self.step_embedding: nn.Parameter | None = (
            None
            if self.scan == "concat"
            else nn.Parameter(torch.randn(config.future_steps, d) * 0.02)
        )
        self.layers = nn.ModuleList(
            MambaLayer(
                width, config.mamba_expand, config.mamba_state, config.mamba_conv, config.dropout
            )
            for _ in range(config.mamba_layers)
        )
        self.score = MLP(width, config.future_steps if self.scan == "concat" else 1)

    def _scan(self, seq: torch.Tensor) -> torch.Tensor:
        """The Mamba layers; recomputed in backward when ``lane_checkpoint`` is set and
        there are two or more layers.

        Checkpointing bounds the saved scan tensors to one layer's at a time; with a single
        layer that is what training keeps anyway (its recomputed tensors live beside every
        other saved activation, as without checkpointing), so the recomputation would
        only cost time. Either way the values, gradients and random draws are the same
        (the recomputation replays the saved generator state).
        """
        recompute = self.checkpoint and len(self.layers) > 1
        for layer in self.layers:
            if recompute and self.training and torch.is_grad_enabled():
                seq = checkpoint(layer, seq, use_reentrant=False)
            else:
                seq = layer(seq)
        return seq

    def forward(
        self, target: torch.Tensor, lanes: torch.Tensor, lane_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Returns ``(lane_logits [B,F,L], cand_index [B,F,c], cand_prob [B,F,c], cand_mask [B,F,c])``."""
        b, num_lanes, d = lanes.shape
        steps = self.future_steps
        order = pack_valid(lane_mask)
        packed = torch.gather(lanes, 1, order[..., None].expand(-1, -1, d))
        if self.scan == "concat":
            if num_lanes == 0:
                packed_logits = lanes.new_zeros(b, steps, 0).float()
            else:
                seq = torch.cat([target[:, None].expand(-1, num_lanes, -1), packed], -1)
                packed_logits = self.score(self._scan(seq)).transpose(1, 2).float()  # [B, F, L]
        else:
            assert self.step_embedding is not None
            if self.scan == "per_step":
                first = target[:, None, :] + self.step_embedding[None]  # [B, F, D]
                seq = torch.cat([first[:, :, None], packed[:, None].expand(-1, steps, -1, -1)], 2)
                seq = self._scan(seq.reshape(b * steps, num_lanes + 1, d))
                lane_states = seq[:, 1:].reshape(b, steps, num_lanes, d)
            else:
                seq = self._scan(torch.cat([target[:, None], packed], 1))
                lane_states = seq[:, None, 1:] + self.step_embedding[None, :, None]  # [B,F,L,D]
            packed_logits = self.score(lane_states).squeeze(-1).float()  # [B, F, L]
        logits = torch.empty_like(packed_logits)
        logits.scatter_(2, order[:, None].expand(-1, steps, -1), packed_logits)
        logits = logits.masked_fill(~lane_mask[:, None], MASKED_LOGIT)
        probs = logits.softmax(-1)
        c = min(self.top_c, num_lanes)
        cand_prob, cand_index = probs.topk(c, dim=-1)
        valid_count = lane_mask.sum(-1)  # [B]
        cand_mask = (
            torch.arange(c, device=lanes.device)[None, None] < valid_count[:, None, None]
        ).expand(-1, steps, -1)
        return logits, cand_index, cand_prob * cand_mask, cand_mask
