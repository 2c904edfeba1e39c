"""The backbone's output for one token per sample, computed from the needed rows only.

Traj-LLM reads one row of the backbone's output: the target agent's (``s[:, 0]`` in
:mod:`trajllm.model`). The reference forward (the backbone's forward on the whole packed
sequence: Hugging Face's GPT-2, or :class:`trajllm.backbone_bert.BertBackbone`) computes
every row of every layer. These functions compute the same row from the same frozen
modules with two exact reductions:

1. **Trailing padding is dropped.** Tokens are packed valid-first (see
   :func:`trajllm.llm.pack_order`), so the columns ``n .. T-1`` with
   ``n = max_b max(valid_count_b, target_pos_b + 1)`` are padding in every sample. A
   padded key gets the weight ``exp(-inf) = 0`` in every softmax and a padded query row
   is read by nothing, so dropping them changes nothing but float summation order.
   Position ids stay ``0 .. n-1``: the same positions the kept tokens had.
2. **The last layer computes one query row.** Keys and values of the last layer need
   every (kept) token; its query, attention output, residual, LayerNorms and
   feed-forward are computed for the target row ``target_pos_b`` only::

       a_b   = softmax(q_{b,p} K_b^T * scaling + mask_b) V_b        (one row per head)
       out_b = FFN-block(Attn-out-block(a_b, x_{b,p}))[b]

   which is row ``p = target_pos_b`` of the full layer's output.

**Dropout noise is drawn as the reference draws it.** In training, every dropout of the
reference forward (embeddings, attention probabilities [B, H, T, T], the two hidden
dropouts [B, T, W] per layer) draws ``bernoulli(1 - p) / (1 - p)`` at the full shape in
the same order; these functions draw the same tensors with the same calls
(:func:`dropout_noise`) and keep the rows and columns they use. The generator's stream,
hence every later random draw of the step, is unchanged, and the kept entries of each
mask are bit-identical to the reference's. Attention with dropout is computed as
torch's math path does (scores, masked softmax that yields 0 for a row with no valid
key, times noise, times V); without dropout ``scaled_dot_product_attention`` is used
with the same boolean key mask the reference passes.

Supported: BERT (MiniLM) and GPT-2 as built by :func:`trajllm.llm.load_backbone`, with
the LoRA wrappers of :func:`trajllm.llm.add_qk_lora` without active LoRA dropout (the
caller uses the reference forward otherwise: LoRA dropout draws [B, T, W] noise inside
the projections, which a row-only query would not draw).
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn


def used_length(valid: torch.Tensor, target_pos: torch.Tensor) -> int:
    """``n = max_b max(valid_count_b, target_pos_b + 1)``: the packed columns anyone reads.

    ``valid`` [B, T] is valid-first per row (packed), ``target_pos`` [B] the target's column.
    """
    if valid.shape[0] == 0:
        return 0
    count = int(valid.sum(1).max().item())
    return max(count, int(target_pos.max().item()) + 1)


def dropout_noise(
    module: nn.Module, shape: tuple[int, ...], like: torch.Tensor
) -> torch.Tensor | None:
    """The multiplier torch's dropout would draw for ``module`` on a tensor of ``shape``.

    ``bernoulli_(1 - p)`` then ``div_(1 - p)`` on a fresh contiguous tensor, exactly the
    draw of ``torch.nn.functional.dropout`` (same kernel, same generator calls), in the dtype
    of ``like`` (the tensor the reference's dropout multiplies: under autocast the
    projections' outputs are bf16/fp16); None when that dropout draws nothing (eval mode
    or ``p == 0``).
    """
    if not isinstance(module, nn.Dropout):
        raise TypeError(f"expected nn.Dropout, got {type(module).__name__}")
    p = float(module.p)
    if not module.training or p == 0.0:
        return None
    if not 0.0 < p < 1.0:
        raise ValueError(f"backbone dropout p={p} outside [0, 1)")
    noise = torch.empty(shape, dtype=like.dtype, device=like.device)
    return noise.bernoulli_(1.0 - p).div_(1.0 - p)


def _rows(x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """``x[b, pos_b]`` kept as a length-1 sequence: [B, T, ...] -> [B, 1, ...]."""
    return x[torch.arange(x.shape[0], device=x.device), pos][:, None]


def _noise_hidden(
    noise: torch.Tensor | None, n: int, pos: torch.Tensor | None
) -> torch.Tensor | None:
    """Hidden-state noise [B, T, W] restricted to the kept columns or the target rows."""
    if noise is None:
        return None
    return noise[:, :n] if pos is None else _rows(noise, pos)


def _noise_attention(
    noise: torch.Tensor | None, n: int, pos: torch.Tensor | None
) -> torch.Tensor | None:
    """Attention noise [B, H, T, T] restricted to [B, H, n, n] or the target rows [B, H, 1, n]."""
    if noise is None:
        return None
    if pos is None:
        return noise[:, :, :n, :n]
    batch = torch.arange(noise.shape[0], device=noise.device)
    return noise[batch, :, pos][:, :, None, :n]


def _apply(x: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor:
    return x if noise is None else x * noise


def _dropout_active(module: nn.Module) -> bool:
    return isinstance(module, nn.Dropout) and module.training and float(module.p) > 0.0


def attend(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    allowed: torch.Tensor,
    scaling: float,
    dropout: nn.Module,
    full_length: int,
    pos: torch.Tensor | None,
) -> torch.Tensor:
    """``(softmax(q k^T * scaling, masked) * noise) @ v`` with ``allowed`` [B, 1, q, n] bool.

    ``noise`` is ``dropout``'s draw at the reference's [B, H, T, T] (T = ``full_length``),
    restricted to the kept columns (``pos`` None) or the target rows; it is drawn after the
    softmax, in the softmax's dtype, as the reference's dropout is. A query row with no
    allowed key gets a zero output (torch's safe softmax, as in the reference's
    attention). Without active dropout this is ``scaled_dot_product_attention``.
    """
    if not _dropout_active(dropout):
        return F.scaled_dot_product_attention(q, k, v, attn_mask=allowed, scale=scaling)
    scores = torch.matmul(q, k.transpose(-1, -2)) * scaling
    scores = scores.masked_fill(~allowed, torch.finfo(scores.dtype).min)
    probs = scores.softmax(-1)
    has_key = allowed.any(-1, keepdim=True)
    if not bool(has_key.all()):
        probs = probs * has_key
    b, heads, _, n = probs.shape
    noise = dropout_noise(dropout, (b, heads, full_length, full_length), probs)
    return torch.matmul(_apply(probs, _noise_attention(noise, n, pos)), v)


def _heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    """[B, S, H * d] -> [B, H, S, d]."""
    b, s, _ = x.shape
    return x.view(b, s, heads, -1).transpose(1, 2)


def _merge(x: torch.Tensor) -> torch.Tensor:
    """[B, H, S, d] -> [B, S, H * d]."""
    b, _, s, _ = x.shape
    return x.transpose(1, 2).reshape(b, s, -1)


def bert_target_forward(
    bert: Any,
    embeds: torch.Tensor,
    valid: torch.Tensor,
    target_pos: torch.Tensor,
    full_length: int,
) -> torch.Tensor:
    """Row ``target_pos_b`` of ``BertModel(inputs_embeds, attention_mask, token_type 0,
    position_ids 0..T-1).last_hidden_state``, [B, W].

    ``embeds`` [B, n, W] are the first ``n`` packed columns (``n`` from
    :func:`used_length`), ``valid`` [B, n] their key mask, ``full_length`` the reference's
    sequence length T (the shape the dropout noise is drawn at).
    """
    b, n, width = embeds.shape
    emb = bert.embeddings
    x = embeds + emb.token_type_embeddings.weight[0]
    x = x + emb.position_embeddings.weight[:n]
    x = emb.LayerNorm(x)
    x = _apply(x, _noise_hidden(dropout_noise(emb.dropout, (b, full_length, width), x), n, None))
    layers = list(bert.encoder.layer)
    keys = valid[:, None, None, :]
    for index, layer in enumerate(layers):
        pos = target_pos if index == len(layers) - 1 else None
        attention = layer.attention.self
        heads = int(attention.num_attention_heads)
        x_query = x if pos is None else _rows(x, pos)
        q = _heads(attention.query(x_query), heads)
        k = _heads(attention.key(x), heads)
        v = _heads(attention.value(x), heads)
        context = attend(
            q, k, v, keys, float(attention.scaling), attention.dropout, full_length, pos
        )
        out = layer.attention.output
        hidden = out.dense(_merge(context))
        noise = dropout_noise(out.dropout, (b, full_length, width), hidden)
        hidden = out.LayerNorm(_apply(hidden, _noise_hidden(noise, n, pos)) + x_query)
        ffn = layer.output.dense(layer.intermediate(hidden))
        noise = dropout_noise(layer.output.dropout, (b, full_length, width), ffn)
        x = layer.output.LayerNorm(_apply(ffn, _noise_hidden(noise, n, pos)) + hidden)
    if not layers:
        return _rows(x, target_pos)[:, 0]
    return x[:, 0]


def gpt2_target_forward(
    gpt2: Any,
    embeds: torch.Tensor,
    valid: torch.Tensor,
    target_pos: torch.Tensor,
    full_length: int,
) -> torch.Tensor:
    """Row ``target_pos_b`` of ``GPT2Model(inputs_embeds, attention_mask, position_ids
    0..T-1).last_hidden_state`` (causal and key-padding mask, final ``ln_f``), [B, W].

    Arguments as for :func:`bert_target_forward`. The fused ``c_attn`` of the last block
    still projects every kept row (its K and V are needed); everything after the
    attention weights is computed for the target row only.
    """
    b, n, width = embeds.shape
    x = embeds + gpt2.wpe.weight[:n]
    x = _apply(x, _noise_hidden(dropout_noise(gpt2.drop, (b, full_length, width), x), n, None))
    causal = torch.ones(n, n, dtype=torch.bool, device=x.device).tril()
    allowed_all = causal[None, None] & valid[:, None, None, :]  # [B, 1, n, n]
    blocks = list(gpt2.h)
    for index, block in enumerate(blocks):
        pos = target_pos if index == len(blocks) - 1 else None
        attention = block.attn
        heads = int(attention.num_heads)
        query, key, value = attention.c_attn(block.ln_1(x)).split(width, dim=2)
        residual = x
        allowed = allowed_all
        if pos is not None:
            query, residual = _rows(query, pos), _rows(x, pos)
            batch = torch.arange(b, device=x.device)
            allowed = allowed_all[batch, :, pos][:, :, None]  # [B, 1, 1, n]
        context = attend(
            _heads(query, heads),
            _heads(key, heads),
            _heads(value, heads),
            allowed,
            float(attention.scaling),
            attention.attn_dropout,
            full_length,
            pos,
        )
        hidden = attention.c_proj(_merge(context))
        noise = dropout_noise(attention.resid_dropout, (b, full_length, width), hidden)
        x = _apply(hidden, _noise_hidden(noise, n, pos)) + residual
        mlp = block.mlp
        ffn = mlp.c_proj(mlp.act(mlp.c_fc(block.ln_2(x))))
        noise = dropout_noise(mlp.dropout, (b, full_length, width), ffn)
        x = x + _apply(ffn, _noise_hidden(noise, n, pos))
    x = gpt2.ln_f(x)
    if not blocks:
        return _rows(x, target_pos)[:, 0]
    return x[:, 0]
