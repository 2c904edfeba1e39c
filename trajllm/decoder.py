"""Multi-modal Laplace decoder (paper Section IV-D).

Inputs for the target: g_0 (its joint encoding), s_0 (its interaction state) and the
candidate lanes M' (top-c segments per future step with their scores). Then

    c_{t,j} = MLP([f~_{l(t,j)}, p_{t,j}]) + e_t          candidate tokens (score-embedded)
    s~      = LN(s_0 + MultiCrossAtt(s_0, M'))            lane-aware guided state
    m_k     = MLP([g_0, s~, q_k, o_k]),  o_k ~ N(0, I)  K mode features, q_k learned
    pi      = softmax_k(MLP(m_k)),  mu_{k,t} = S * sum_{u<=t} d_{k,u},  d_k = MLP(m_k) in R^{F x 2}
    b_k     = S * (ELU(MLP(m_k)) + 1 + 1e-3) > 0

with S = ``POSITION_SCALE`` (10 m): the heads work in the encoder's units (inputs are
divided by S), and only the output is in metres. The last Linear of the location head is
initialised at 1/S of its default draw, so the initial prediction in metres is that of a
head emitting metres directly; what S changes is that a unit step of the head moves the
prediction S metres, as a unit of input is S metres
(``docs/decisions/003-model-fixes.md``). With ``detach_mode_head``, pi reads m_k
detached (the classification loss then trains the probability MLP only).

The latent o_k is sampled in training mode and is zero (the prior mean) in eval mode,
so evaluation is deterministic. Without lane candidates (variant ``no_lane`` or a
sample without lanes) the cross-attention contributes nothing and s~ = LN(s_0).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from trajllm.config import TrajLLMConfig
from trajllm.encoder import MLP, POSITION_SCALE, masked_attention


class LaplaceDecoder(nn.Module):
    def __init__(self, config: TrajLLMConfig) -> None:
        super().__init__()
        d = config.hidden
        self.num_modes = config.num_modes
        self.future_steps = config.future_steps
        self.latent_dim = config.latent_dim
        self.uses_lanes = config.uses_lane
        if self.uses_lanes:  # built only when used: no unused parameters in w/o Lane
            self.candidate_embed = MLP(d + 1, d)
            self.candidate_step = nn.Parameter(torch.randn(config.future_steps, d) * 0.02)
            self.lane_attention = nn.MultiheadAttention(
                d, config.num_heads, dropout=config.dropout, batch_first=True
            )
        self.lane_norm = nn.LayerNorm(d)
        self.mode_queries = nn.Parameter(torch.randn(config.num_modes, d))
        self.mode_mlp = MLP(3 * d + config.latent_dim, d, hidden=2 * d)
        self.prob_head = MLP(d, 1)
        self.loc_head = MLP(d, config.future_steps * 2, hidden=2 * d)
        self.scale_head = MLP(d, config.future_steps * 2, hidden=2 * d)
        self.output_scale = POSITION_SCALE
        self.detach_mode_head = config.detach_mode_head
        last = self.loc_head.net[-1]
        assert isinstance(last, nn.Linear)
        with torch.no_grad():
            last.weight.div_(POSITION_SCALE)
            last.bias.div_(POSITION_SCALE)

    def forward(
        self,
        g_target: torch.Tensor,
        s_target: torch.Tensor,
        lanes: torch.Tensor | None = None,
        cand_index: torch.Tensor | None = None,
        cand_prob: torch.Tensor | None = None,
        cand_mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Returns ``(loc [B,K,F,2], scale [B,K,F,2], mode_logits [B,K])``."""
        b, d = s_target.shape
        if (
            self.uses_lanes
            and lanes is not None
            and cand_index is not None
            and cand_prob is not None
            and cand_mask is not None
        ):
            steps, c = cand_index.shape[1], cand_index.shape[2]
            flat = cand_index.reshape(b, steps * c)
            feats = torch.gather(lanes, 1, flat[..., None].expand(-1, -1, d))
            tokens = self.candidate_embed(
                torch.cat([feats, cand_prob.reshape(b, -1, 1).to(feats.dtype)], -1)
            )
            tokens = tokens + self.candidate_step[:steps].repeat_interleave(c, 0)[None]
            attended = masked_attention(
                self.lane_attention, s_target[:, None], tokens, cand_mask.reshape(b, -1)
            )
            s_lane = self.lane_norm(s_target + attended[:, 0])
        else:
            s_lane = self.lane_norm(s_target)
        k = self.num_modes
        if self.training and self.latent_dim:
            latent = torch.randn(
                b, k, self.latent_dim, device=s_target.device, dtype=s_target.dtype
            )
        else:
            latent = s_target.new_zeros(b, k, self.latent_dim)
        context = torch.cat([g_target, s_lane], -1)[:, None].expand(-1, k, -1)
        queries = self.mode_queries[None].expand(b, -1, -1)
        modes = self.mode_mlp(torch.cat([context, queries, latent], -1))
        mode_logits = self.prob_head(modes.detach() if self.detach_mode_head else modes).squeeze(-1)
        steps = self.loc_head(modes).view(b, k, self.future_steps, 2)
        loc = steps.cumsum(2)  # per-step displacements: a constant output is a straight line
        scale = F.elu(self.scale_head(modes).view(b, k, self.future_steps, 2)) + 1.0 + 1e-3
        if self.output_scale != 1.0:
            loc, scale = loc * self.output_scale, scale * self.output_scale
        return loc, scale, mode_logits
