"""A BERT encoder (the MiniLM backbone) in plain torch, loaded from ``config.json`` and
``model.safetensors``.

The module tree, the parameter names and their order are those of Hugging Face's
``BertModel(add_pooling_layer=False)``, so a checkpoint's frozen-parameter names and
digest (:mod:`trajbench.harness.experiment.checkpoint`), :func:`trajllm.llm.add_qk_lora`
and :mod:`trajllm.target_forward` see the same model::

    embeddings.{word,position,token_type}_embeddings, embeddings.LayerNorm, embeddings.dropout
    encoder.layer[i].attention.self.{query,key,value,dropout}
    encoder.layer[i].attention.output.{dense,LayerNorm,dropout}
    encoder.layer[i].intermediate.dense          (then GELU, the erf form)
    encoder.layer[i].output.{dense,LayerNorm,dropout}

The forward on a whole sequence is Hugging Face's with ``attn_implementation="sdpa"``,
the same torch calls in the same order:

    x_0 = Dropout(LayerNorm(inputs_embeds + E_type[token_type] + E_pos[position]))
    a   = SDPA(W_q x, W_k x, W_v x, mask, dropout_p = p_attn if training else 0,
               scale = d_head^-1/2)                                    (per head)
    h   = LayerNorm(Dropout(W_o a) + x)
    x'  = LayerNorm(Dropout(W_2 GELU(W_1 h)) + h)

with ``mask`` the boolean key mask ``valid[b, None, None, :]`` expanded to [B, 1, T, T],
or None when every token is valid (Hugging Face's padding-free skip). Outputs and
dropout draws are bit-identical to ``BertModel``'s (``tests/test_plain_backbone.py``).

Only the first ``layers`` encoder layers are read from the weights file; nothing is
initialised (the modules are made on the ``meta`` device with their initialisers
switched off and the loaded tensors are assigned), so building the backbone draws no
random numbers and imports neither ``transformers`` nor ``torch._dynamo``. Each tensor
is copied into its own storage, which torch's allocator aligns to 64 bytes: the tensors
safetensors returns lie at the file's offsets, and on unaligned weights the CPU matrix
kernels of a small batch round differently (a one-sample batch's predictions moved by
4e-6 m).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from trajbench.core.errors import ConfigError, WeightsUnavailableError

META = torch.device("meta")
WEIGHTS_FILE = "model.safetensors"


@dataclass
class BertSettings:
    """The ``config.json`` fields the encoder reads (Hugging Face's ``BertConfig`` names).

    The dropout fields are set by :func:`trajllm.llm.set_backbone_dropout` with the
    modules' ``p``; they describe the model, the modules' ``p`` is what runs.
    """

    hidden_size: int
    num_attention_heads: int
    intermediate_size: int
    num_hidden_layers: int
    vocab_size: int
    max_position_embeddings: int
    type_vocab_size: int = 2
    layer_norm_eps: float = 1e-12
    pad_token_id: int = 0
    hidden_dropout_prob: float = 0.1
    attention_probs_dropout_prob: float = 0.1

    @classmethod
    def from_json(cls, path: Path) -> BertSettings:
        """The settings of a BERT ``config.json``; a ConfigError for another model."""
        try:
            raw: dict[str, Any] = json.loads(path.read_text())
        except (OSError, ValueError) as error:
            raise ConfigError(f"{path}: cannot read the backbone config ({error})") from None
        if not isinstance(raw, dict):
            raise ConfigError(f"{path}: not a JSON object")
        return cls.from_mapping(raw, path)

    @classmethod
    def from_mapping(cls, raw: dict[str, Any], path: Path) -> BertSettings:
        """The settings of the BERT config values ``raw`` read from ``path`` (named in
        the errors); a ConfigError for another model."""
        wanted = {
            "model_type": "bert",
            "hidden_act": "gelu",
            "position_embedding_type": "absolute",
            "is_decoder": False,
            "add_cross_attention": False,
        }
        for key, value in wanted.items():
            if raw.get(key, value) != value:
                raise ConfigError(f"{path}: {key}={raw[key]!r}; the BERT backbone needs {value!r}")
        names = {field.name for field in dataclasses.fields(cls)}
        try:
            settings = cls(**{k: v for k, v in raw.items() if k in names})
        except TypeError as error:
            raise ConfigError(f"{path}: not a BERT config ({error})") from None
        if settings.hidden_size % settings.num_attention_heads:
            raise ConfigError(
                f"{path}: hidden_size {settings.hidden_size} is not a multiple of "
                f"num_attention_heads {settings.num_attention_heads}"
            )
        return settings


class BackboneOutput(NamedTuple):
    """What :meth:`BertBackbone.forward` returns (Hugging Face's field name)."""

    last_hidden_state: torch.Tensor


class _LoadedLinear(nn.Linear):
    """nn.Linear whose parameters are assigned from the weights file: no initialiser."""

    def reset_parameters(self) -> None:
        pass


class _LoadedLayerNorm(nn.LayerNorm):
    """nn.LayerNorm whose parameters are assigned from the weights file: no initialiser."""

    def reset_parameters(self) -> None:
        pass


class _LoadedEmbedding(nn.Embedding):
    """nn.Embedding whose weight is assigned from the weights file: no initialiser."""

    def reset_parameters(self) -> None:
        pass


def _linear(inputs: int, outputs: int) -> nn.Linear:
    return _LoadedLinear(inputs, outputs, device=META)


def _norm(settings: BertSettings) -> nn.LayerNorm:
    return _LoadedLayerNorm(settings.hidden_size, eps=settings.layer_norm_eps, device=META)


class BertEmbeddings(nn.Module):
    """Word (unused: the model feeds ``inputs_embeds``), position and token-type
    embeddings, LayerNorm and dropout."""

    def __init__(self, settings: BertSettings) -> None:
        super().__init__()
        width = settings.hidden_size
        self.word_embeddings: nn.Embedding = _LoadedEmbedding(
            settings.vocab_size, width, padding_idx=settings.pad_token_id, device=META
        )
        self.position_embeddings: nn.Embedding = _LoadedEmbedding(
            settings.max_position_embeddings, width, device=META
        )
        self.token_type_embeddings: nn.Embedding = _LoadedEmbedding(
            settings.type_vocab_size, width, device=META
        )
        self.LayerNorm = _norm(settings)
        self.dropout = nn.Dropout(settings.hidden_dropout_prob)

    def forward(
        self, inputs_embeds: torch.Tensor, token_type_ids: torch.Tensor, position_ids: torch.Tensor
    ) -> torch.Tensor:
        x = inputs_embeds + self.token_type_embeddings(token_type_ids)
        x = x + self.position_embeddings(position_ids)
        return self.dropout(self.LayerNorm(x))


class BertSelfAttention(nn.Module):
    """Multi-head self-attention: ``SDPA(W_q x, W_k x, W_v x)`` per head."""

    def __init__(self, settings: BertSettings) -> None:
        super().__init__()
        width = settings.hidden_size
        self.num_attention_heads = settings.num_attention_heads
        self.attention_head_size = width // settings.num_attention_heads
        self.all_head_size = width
        self.scaling = self.attention_head_size**-0.5
        self.query: nn.Module = _linear(width, width)
        self.key: nn.Module = _linear(width, width)
        self.value: nn.Module = _linear(width, width)
        self.dropout = nn.Dropout(settings.attention_probs_dropout_prob)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        shape = (*x.shape[:-1], -1, self.attention_head_size)
        q = self.query(x).view(shape).transpose(1, 2)
        k = self.key(x).view(shape).transpose(1, 2)
        v = self.value(x).view(shape).transpose(1, 2)
        context = F.scaled_dot_product_attention(
            q,
            k,
            v,
            attn_mask=mask,
            dropout_p=self.dropout.p if self.training else 0.0,
            scale=self.scaling,
            is_causal=False,
        )
        context = context.transpose(1, 2).contiguous()
        return context.reshape(*x.shape[:-1], -1).contiguous()


class BertResidualOutput(nn.Module):
    """``LayerNorm(Dropout(dense(y)) + residual)``: the block after the attention
    (``attention.output``, y of width W) and after the feed-forward (``output``, y of the
    intermediate width)."""

    def __init__(self, settings: BertSettings, inputs: int) -> None:
        super().__init__()
        self.dense = _linear(inputs, settings.hidden_size)
        self.LayerNorm = _norm(settings)
        self.dropout = nn.Dropout(settings.hidden_dropout_prob)

    def forward(self, hidden: torch.Tensor, residual: torch.Tensor) -> torch.Tensor:
        return self.LayerNorm(self.dropout(self.dense(hidden)) + residual)


class BertAttention(nn.Module):
    """Self-attention and its output block."""

    def __init__(self, settings: BertSettings) -> None:
        super().__init__()
        self.self = BertSelfAttention(settings)
        self.output = BertResidualOutput(settings, settings.hidden_size)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        return self.output(self.self(x, mask), x)


class BertIntermediate(nn.Module):
    """``GELU(dense(h))`` (the exact, erf form: ``torch.nn.functional.gelu``)."""

    def __init__(self, settings: BertSettings) -> None:
        super().__init__()
        self.dense = _linear(settings.hidden_size, settings.intermediate_size)

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        return F.gelu(self.dense(hidden))


class BertLayer(nn.Module):
    """One encoder layer: attention block, then feed-forward block."""

    def __init__(self, settings: BertSettings) -> None:
        super().__init__()
        self.attention = BertAttention(settings)
        self.intermediate = BertIntermediate(settings)
        self.output = BertResidualOutput(settings, settings.intermediate_size)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        hidden = self.attention(x, mask)
        return self.output(self.intermediate(hidden), hidden)


class BertEncoder(nn.Module):
    """The stack of layers, ``encoder.layer``."""

    def __init__(self, settings: BertSettings, layers: int) -> None:
        super().__init__()
        self.layer = nn.ModuleList(BertLayer(settings) for _ in range(layers))


class BertBackbone(nn.Module):
    """BERT without pooler (module doc); ``config`` holds its :class:`BertSettings`,
    ``num_hidden_layers`` the layers it has."""

    def __init__(self, settings: BertSettings) -> None:
        super().__init__()
        self.config = settings
        self.embeddings = BertEmbeddings(settings)
        self.encoder = BertEncoder(settings, settings.num_hidden_layers)

    def forward(
        self,
        inputs_embeds: torch.Tensor,
        attention_mask: torch.Tensor,
        token_type_ids: torch.Tensor | None = None,
        position_ids: torch.Tensor | None = None,
    ) -> BackboneOutput:
        """Every token's last hidden state [B, T, W] for ``inputs_embeds`` [B, T, W] and
        the key mask ``attention_mask`` [B, T] (non-zero: valid). ``token_type_ids``
        default to 0, ``position_ids`` to ``0 .. T-1``."""
        b, t = inputs_embeds.shape[:2]
        device = inputs_embeds.device
        if position_ids is None:
            position_ids = torch.arange(t, device=device)[None].expand(b, -1)
        if token_type_ids is None:
            token_type_ids = torch.zeros(b, t, dtype=torch.long, device=device)
        x = self.embeddings(inputs_embeds, token_type_ids, position_ids)
        valid = attention_mask.to(torch.bool)
        mask = None if bool(valid.all()) else valid[:, None, None, :].expand(b, 1, t, t)
        for layer in self.encoder.layer:
            x = layer(x, mask)
        return BackboneOutput(x)


def load_bert(directory: Path, layers: int | None = None) -> BertBackbone:
    """The BERT of ``directory`` (``config.json``, ``model.safetensors``) with its first
    ``layers`` encoder layers (None: all), read from the file and nothing else."""
    settings = BertSettings.from_json(directory / "config.json")
    available = settings.num_hidden_layers
    kept = available if layers is None else layers
    if not 0 <= kept <= available:
        raise ConfigError(f"backbone_layers={kept} but MiniLM has {available} layers")
    settings.num_hidden_layers = kept
    model = BertBackbone(settings)
    weights = directory / WEIGHTS_FILE
    if not weights.is_file():
        raise WeightsUnavailableError(f"{directory}: no {WEIGHTS_FILE}; reinstall the backbone")
    from safetensors import SafetensorError, safe_open

    names = [name for name, _ in model.named_parameters()]
    state: dict[str, torch.Tensor] = {}
    try:
        with safe_open(str(weights), framework="pt") as handle:
            stored = set(handle.keys())
            prefix = "" if names[0] in stored else "bert."
            missing = [name for name in names if prefix + name not in stored]
            if missing:
                raise ConfigError(f"{weights}: no tensor {prefix + missing[0]}")
            for name in names:  # own, aligned storage: not a view into the file's buffer
                state[name] = handle.get_tensor(prefix + name).clone()
    except SafetensorError as error:
        raise ConfigError(f"{weights}: cannot read the weights ({error})") from None
    model.load_state_dict(state, strict=True, assign=True)
    return model
