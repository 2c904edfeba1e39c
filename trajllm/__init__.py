"""Traj-LLM (Lan et al.): sparse context encoding, LLM with Q/K LoRA, Mamba lane awareness, Laplace decoder.

The model names are imported on first use, so that ``trajllm.config`` and
``trajllm.presets`` (read by ``trajbench --help``) load without torch.
"""

from __future__ import annotations

import importlib
from typing import Any

from trajllm.config import VARIANTS, TrajLLMConfig
from trajllm.presets import PRESET_NAMES, PRESETS, Preset, get_preset, preset

_MODEL_NAMES = (
    "TrajLLM",
    "TrajLLMOutput",
    "backbone_label",
    "build_model",
    "count_parameters",
    "count_trainable_parameters",
)


def __getattr__(name: str) -> Any:
    if name in _MODEL_NAMES:
        return getattr(importlib.import_module("trajllm.model"), name)
    raise AttributeError(f"module 'trajllm' has no attribute {name!r}")


__all__ = [
    "PRESETS",
    "PRESET_NAMES",
    "VARIANTS",
    "Preset",
    "TrajLLMConfig",
    "get_preset",
    "preset",
    *_MODEL_NAMES,
]
