"""Traj-LLM's models for counting parameters: the backbone from its config.json alone.

A parameter count depends on shapes, not on values, so ``trajbench params`` needs
neither the pretrained weights nor the ``transformers`` package (whose import is most of
the time of a short command). :func:`counting_model` builds the model as training does,
except that the frozen backbone has no weights: its Hugging Face parameter names and
shapes on the ``meta`` device (no memory, no initialisation), read from the backbone's
``config.json``:

- BERT / MiniLM: the model's own :class:`trajllm.backbone_bert.BertBackbone`, which is
  built on the meta device before its weights are assigned, here never assigned.
- GPT-2 (:class:`GPT2Shapes`): ``wte`` (V x E), ``wpe`` (P x E); per block ``ln_1``, ``attn.c_attn``
  (Conv1D, weight E x 3E), ``attn.c_proj`` (E x E), ``ln_2``, ``mlp.c_fc`` (E x I),
  ``mlp.c_proj`` (I x E), with I = ``n_inner`` or 4E; ``ln_f``.

Every other module (LoRA on the stand-in's Q/K projections included) is the model's
own, built by :func:`trajllm.build_model`. ``tests/test_trajllm_params.py`` checks that
every variant's trainable, total and per-module counts equal the instantiated model's.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import torch
from torch import nn

from trajbench.core.errors import ConfigError, DataError, WeightsUnavailableError
from trajllm.config import TrajLLMConfig

META = torch.device("meta")
WEIGHT_FILES = ("model.safetensors", "pytorch_model.bin")
# transformers.GPT2Config's defaults (the random-gpt2 backbone sets only the three sizes)
GPT2_DEFAULTS = {"vocab_size": 50257, "n_positions": 1024, "n_inner": None}


class _Shapes(nn.Module):
    """Uninitialised parameters of the given shapes on the meta device (``torch.empty``
    only: an ``nn.init`` call on meta tensors would import ``torch._dynamo``)."""

    def __init__(self, **shapes: tuple[int, ...]) -> None:
        super().__init__()
        for name, shape in shapes.items():
            self.register_parameter(name, nn.Parameter(torch.empty(shape, device=META)))


def _conv1d(inputs: int, outputs: int) -> nn.Module:
    """GPT-2's Conv1D: weight [inputs, outputs] (transposed against nn.Linear), bias."""
    return _Shapes(weight=(inputs, outputs), bias=(outputs,))


def _norm(width: int) -> nn.Module:
    return _Shapes(weight=(width,), bias=(width,))


def _embedding(rows: int, width: int) -> nn.Module:
    return _Shapes(weight=(rows, width))


def _module(**children: nn.Module) -> nn.Module:
    module = nn.Module()
    for name, child in children.items():
        module.add_module(name, child)
    return module


class GPT2Shapes(nn.Module):
    """GPT2Model's parameters, names and shapes only (module doc)."""

    def __init__(self, hf: dict[str, Any], layers: int) -> None:
        super().__init__()
        e = int(hf["n_embd"])
        inner = int(hf.get("n_inner") or 4 * e)
        self.config = SimpleNamespace(hidden_size=e, n_layer=layers)
        self.wte = _embedding(int(hf["vocab_size"]), e)
        self.wpe = _embedding(int(hf["n_positions"]), e)
        self.h = nn.ModuleList(
            _module(
                ln_1=_norm(e),
                attn=_module(c_attn=_conv1d(e, 3 * e), c_proj=_conv1d(e, e)),
                ln_2=_norm(e),
                mlp=_module(c_fc=_conv1d(e, inner), c_proj=_conv1d(inner, e)),
            )
            for _ in range(layers)
        )
        self.ln_f = _norm(e)


def _read_config(path: Path) -> dict[str, Any]:
    try:
        values = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise DataError(f"{path}: not a readable config.json ({error})") from None
    if not isinstance(values, dict):
        raise DataError(f"{path}: not a JSON object")
    return values


def gpt2_files(config: TrajLLMConfig) -> Path | None:
    """The folder holding GPT-2's config.json and weights: ``backbone_path``, else the
    Hugging Face cache of the hub id; None where either file is missing."""
    from trajllm.llm import GPT2_HUB_ID

    if config.backbone_path:
        folder = Path(config.backbone_path)
    else:
        from huggingface_hub import try_to_load_from_cache

        found = try_to_load_from_cache(GPT2_HUB_ID, "config.json")
        if not isinstance(found, str):
            return None
        folder = Path(found).parent
    has_weights = any((folder / name).is_file() for name in WEIGHT_FILES)
    return folder if (folder / "config.json").is_file() and has_weights else None


def backbone_config(config: TrajLLMConfig) -> tuple[str, dict[str, Any]]:
    """(``bert`` | ``gpt2``, the backbone's config.json values). A ``gpt2`` backbone
    whose files are not on this machine raises WeightsUnavailableError."""
    from trajllm.llm import gpt2_source, minilm_model_dir

    if config.backbone == "minilm":
        return "bert", _read_config(minilm_model_dir() / "config.json")
    if config.backbone == "gpt2":
        source = gpt2_source(config)
        folder = gpt2_files(config)
        if folder is None:
            where = (
                f"local directory {source}"
                if config.backbone_path
                else f"the Hugging Face cache (id {source!r})"
            )
            raise WeightsUnavailableError(
                f"GPT-2 weights not found in {where}: it needs config.json and "
                f"{' or '.join(WEIGHT_FILES)}; pass such a directory with --backbone-path DIR, "
                "or choose --backbone minilm or --backbone random-gpt2"
            )
        return "gpt2", _read_config(folder / "config.json")
    return "gpt2", {
        **GPT2_DEFAULTS,
        "n_layer": config.random_gpt2_layers,
        "n_embd": config.random_gpt2_width,
        "n_head": config.random_gpt2_heads,
    }


def backbone_shapes(config: TrajLLMConfig) -> nn.Module:
    """The stand-in backbone of ``config``, truncated to ``backbone_layers`` blocks (the
    errors of :func:`trajllm.llm.load_backbone` for more blocks than it has)."""
    kind, hf = backbone_config(config)
    available = int(hf["num_hidden_layers"] if kind == "bert" else hf["n_layer"])
    layers = available if config.backbone_layers is None else config.backbone_layers
    if layers > available:
        owner = "MiniLM" if kind == "bert" else "the GPT-2 model"
        raise ConfigError(f"backbone_layers={layers} but {owner} has {available} layers")
    if kind == "bert":
        from trajllm.backbone_bert import BertBackbone, BertSettings
        from trajllm.llm import minilm_model_dir

        settings = BertSettings.from_mapping(hf, minilm_model_dir() / "config.json")
        settings.num_hidden_layers = layers
        return BertBackbone(settings)  # built on the meta device, nothing initialised
    return GPT2Shapes(hf, layers)


@contextmanager
def _backbone_from_shapes() -> Iterator[None]:
    """While open, :class:`trajllm.llm.InteractionModule` builds :func:`backbone_shapes`
    in place of the loaded backbone (the one function it calls for it)."""
    from trajllm import llm

    loaded = llm.load_backbone
    llm.load_backbone = backbone_shapes  # type: ignore[assignment]
    try:
        yield
    finally:
        llm.load_backbone = loaded


def counting_model(config: TrajLLMConfig) -> nn.Module:
    """The model of ``config`` with a stand-in backbone (module doc): the same parameter
    names, shapes and trainable flags as :func:`trajllm.build_model`'s."""
    from trajllm.model import build_model

    with _backbone_from_shapes():
        return build_model(config)
