"""Sparse context joint encoding (paper Section IV-A).

Agents and lane segments are vectorised, embedded by a GRU + MLP each, then fused:

    h~ = MultiSelfAtt(h, h)                 agent <-> agent (masked)
    h~ = GLU(h, h~)                          gated: LN(h + a * sigmoid(b)), [a, b] = W [h, h~]
    f~ = f + MultiCrossAtt(f, h~)            lane <- agent
    h~ = h~ + MultiCrossAtt(h~, f~)          agent <- lane
    g  = concat_tokens[h~, f~]               [B, N + L, D]

Every residual is followed by a LayerNorm. Padded agents / lanes are excluded as keys
everywhere; a query with no valid key (a sample without lanes) gets a zero update
instead of the NaN that a fully masked softmax would give.

Per-vector features (all in the target's frame, in units of ``POSITION_SCALE`` = 10 m):

- agent step t (t = 1..H-1): start p_{t-1}, end p_t, displacement p_t - p_{t-1}, valid
  flag, time t / (H-1), agent-type one-hot, is-target flag.
- lane vector j (j = 1..P-1): start, end, displacement, valid flag, connector flag,
  predecessor indicator.

The GRU keeps its hidden state across invalid vectors (h_j = h_{j-1} where a vector is
missing), so missing history points and padded lane points change nothing.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

POSITION_SCALE = 10.0  # metres per feature unit: keeps GRU inputs of scenes +-100 m near 1
AGENT_STEP_FEATURES = 8  # start(2), end(2), displacement(2), valid, time
LANE_VECTOR_FEATURES = 9  # start(2), end(2), displacement(2), valid, connector, predecessor


class MLP(nn.Module):
    """Linear -> LayerNorm -> ReLU -> Linear (the small block used throughout).

    The hidden width defaults to the input width (never to a 1-wide output, whose
    LayerNorm would output a constant).
    """

    def __init__(self, in_features: int, out_features: int, hidden: int | None = None) -> None:
        super().__init__()
        hidden = hidden or in_features
        self.net = nn.Sequential(
            nn.Linear(in_features, hidden),
            nn.LayerNorm(hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, out_features),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def masked_attention(
    attention: nn.MultiheadAttention,
    query: torch.Tensor,
    keys: torch.Tensor,
    key_mask: torch.Tensor,
) -> torch.Tensor:
    """``attention(query, keys, keys)`` ignoring keys where ``key_mask`` is False.

    Rows of a sample with no valid key return zeros (not NaN). Self-attention (``query is
    keys``) passes the mask as ``key_padding_mask`` (what torch's fused eval path takes);
    cross-attention passes the same mask as a boolean ``attn_mask`` [B * heads, Q, K],
    which torch turns into the same additive ``-inf`` mask: its ``key_padding_mask`` check
    (``torch._check_with``) imports sympy, 0.5 CPU s of a short command.
    """
    if keys.shape[1] == 0:  # no key slots at all (a batch collated with zero lanes)
        return torch.zeros_like(query)
    has_key = key_mask.any(dim=-1)  # [B]
    safe_mask = key_mask.clone()
    safe_mask[:, 0] |= ~has_key  # one dummy key keeps the softmax finite; zeroed below
    if query is keys:
        out, _ = attention(query, keys, keys, key_padding_mask=~safe_mask, need_weights=False)
    else:
        b, q, k = query.shape[0], query.shape[1], keys.shape[1]
        heads = attention.num_heads
        blocked = (~safe_mask)[:, None, None, :].expand(b, heads, q, k).reshape(b * heads, q, k)
        out, _ = attention(query, keys, keys, attn_mask=blocked, need_weights=False)
    return out * has_key[:, None, None].to(out.dtype)


class MaskedGRU(nn.Module):
    """A GRU over [M, S, C] that carries its state over invalid steps; returns [M, hidden].

    ``h_0 = 0``, ``h_s = valid_s ? GRUCell(x_s, h_{s-1}) : h_{s-1}``. Two exact
    shortcuts: a row that is never valid (a padded agent or lane) keeps ``h = 0`` and is
    not run (unless no row is valid, so the cell always gets its, then zero, gradient);
    at a step where every run row is valid the update is taken without the select.
    """

    def __init__(self, in_features: int, hidden: int) -> None:
        super().__init__()
        self.cell = nn.GRUCell(in_features, hidden)
        self.hidden = hidden

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        used = valid.any(1)  # [M]
        if bool(used.all()) or not bool(used.any()):
            return self._run(x, valid)
        keep = used.nonzero()[:, 0]
        state = self._run(x[keep], valid[keep])
        return x.new_zeros(x.shape[0], self.hidden).index_copy(0, keep, state)

    def _run(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        state = x.new_zeros(x.shape[0], self.hidden)
        every = valid.all(0).tolist()  # [S]: steps where no row needs the select
        for step in range(x.shape[1]):
            updated = self.cell(x[:, step], state)
            state = updated if every[step] else torch.where(valid[:, step, None], updated, state)
        return state


def agent_vectors(
    history: torch.Tensor, history_mask: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """[B, N, H, 2] positions -> ([B, N, H-1, 8] vector features, [B, N, H-1] valid)."""
    history = history / POSITION_SCALE
    start, end = history[..., :-1, :], history[..., 1:, :]
    valid = history_mask[..., :-1] & history_mask[..., 1:]
    steps = history.shape[-2] - 1
    time = torch.arange(1, steps + 1, device=history.device, dtype=history.dtype) / max(steps, 1)
    time = time.expand(*valid.shape)
    feats = torch.cat(
        [start, end, end - start, valid[..., None].to(history.dtype), time[..., None]], -1
    )
    return feats * valid[..., None].to(history.dtype), valid


def lane_vectors(
    points: torch.Tensor,
    point_mask: torch.Tensor,
    connector: torch.Tensor,
    predecessor: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """[B, L, P, 2] centreline points -> ([B, L, P-1, 9] vector features, [B, L, P-1] valid)."""
    points = points / POSITION_SCALE
    start, end = points[..., :-1, :], points[..., 1:, :]
    valid = point_mask[..., :-1] & point_mask[..., 1:]
    count = valid.shape[-1]
    flags = torch.stack([connector, predecessor], -1)[:, :, None, :].expand(-1, -1, count, -1)
    feats = torch.cat(
        [start, end, end - start, valid[..., None].to(points.dtype), flags.to(points.dtype)], -1
    )
    return feats * valid[..., None].to(points.dtype), valid


class GatedFusion(nn.Module):
    """The paper's GLU(h, h~): LN(h + a * sigmoid(b)) with [a, b] = W [h, h~] + c."""

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.proj = nn.Linear(2 * hidden, 2 * hidden)
        self.norm = nn.LayerNorm(hidden)

    def forward(self, h: torch.Tensor, h_att: torch.Tensor) -> torch.Tensor:
        return self.norm(h + F.glu(self.proj(torch.cat([h, h_att], -1)), dim=-1))


class FusionLayer(nn.Module):
    """One round of agent-agent, lane<-agent and agent<-lane attention (equations 1-4)."""

    def __init__(self, hidden: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.agent_self = nn.MultiheadAttention(hidden, heads, dropout=dropout, batch_first=True)
        self.glu = GatedFusion(hidden)
        self.lane_from_agent = nn.MultiheadAttention(
            hidden, heads, dropout=dropout, batch_first=True
        )
        self.agent_from_lane = nn.MultiheadAttention(
            hidden, heads, dropout=dropout, batch_first=True
        )
        self.lane_norm = nn.LayerNorm(hidden)
        self.agent_norm = nn.LayerNorm(hidden)
        self.drop = nn.Dropout(dropout)

    def forward(
        self, h: torch.Tensor, agent_mask: torch.Tensor, f: torch.Tensor, lane_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        h_att = masked_attention(self.agent_self, h, h, agent_mask)
        h = self.glu(h, self.drop(h_att))
        f = self.lane_norm(f + self.drop(masked_attention(self.lane_from_agent, f, h, agent_mask)))
        h = self.agent_norm(h + self.drop(masked_attention(self.agent_from_lane, h, f, lane_mask)))
        return h, f


class SparseContextEncoder(nn.Module):
    """Batch tensors -> agent tokens h~ [B, N, D], lane tokens f~ [B, L, D]."""

    def __init__(
        self, hidden: int, heads: int, layers: int, num_agent_types: int, dropout: float
    ) -> None:
        super().__init__()
        self.num_agent_types = num_agent_types
        self.hidden = hidden
        agent_in = AGENT_STEP_FEATURES + num_agent_types + 1
        self.agent_gru = MaskedGRU(agent_in, hidden)
        self.agent_mlp = MLP(hidden + num_agent_types + 1, hidden)
        self.lane_gru = MaskedGRU(LANE_VECTOR_FEATURES, hidden)
        self.lane_mlp = MLP(hidden + 2, hidden)
        self.layers = nn.ModuleList(FusionLayer(hidden, heads, dropout) for _ in range(layers))

    def embed_agents(
        self, history: torch.Tensor, history_mask: torch.Tensor, agent_type: torch.Tensor
    ) -> torch.Tensor:
        b, n = history.shape[:2]
        feats, valid = agent_vectors(history, history_mask)
        one_hot = F.one_hot(agent_type.clamp(0, self.num_agent_types - 1), self.num_agent_types)
        is_target = torch.zeros(b, n, 1, device=history.device, dtype=history.dtype)
        is_target[:, 0] = 1.0
        attributes = torch.cat([one_hot.to(history.dtype), is_target], -1)  # [B, N, T+1]
        steps = feats.shape[2]
        per_step = torch.cat([feats, attributes[:, :, None].expand(-1, -1, steps, -1)], -1)
        state = self.agent_gru(per_step.flatten(0, 1), valid.flatten(0, 1)).view(b, n, self.hidden)
        return self.agent_mlp(torch.cat([state, attributes], -1))

    def embed_lanes(
        self,
        points: torch.Tensor,
        point_mask: torch.Tensor,
        connector: torch.Tensor,
        predecessor: torch.Tensor,
    ) -> torch.Tensor:
        b, lanes = points.shape[:2]
        feats, valid = lane_vectors(points, point_mask, connector, predecessor)
        state = self.lane_gru(feats.flatten(0, 1), valid.flatten(0, 1)).view(b, lanes, self.hidden)
        flags = torch.stack([connector, predecessor], -1).to(points.dtype)
        return self.lane_mlp(torch.cat([state, flags], -1))

    def forward(
        self,
        history: torch.Tensor,
        history_mask: torch.Tensor,
        agent_mask: torch.Tensor,
        agent_type: torch.Tensor,
        lane_points: torch.Tensor,
        lane_point_mask: torch.Tensor,
        lane_mask: torch.Tensor,
        lane_is_connector: torch.Tensor,
        lane_has_predecessor: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.embed_agents(history, history_mask, agent_type)
        f = self.embed_lanes(lane_points, lane_point_mask, lane_is_connector, lane_has_predecessor)
        for layer in self.layers:
            h, f = layer(h, agent_mask, f, lane_mask)
        return h, f
