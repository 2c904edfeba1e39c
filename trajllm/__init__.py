"""Traj-LLM (Lan et al.): sparse context encoding, LLM with Q/K LoRA, Mamba lane awareness, Laplace decoder."""

from trajllm.config import PRESETS, VARIANTS, TrajLLMConfig, preset
from trajllm.model import (
    TrajLLM,
    TrajLLMOutput,
    backbone_label,
    build_model,
    count_parameters,
    count_trainable_parameters,
)

__all__ = [
    "PRESETS",
    "VARIANTS",
    "TrajLLM",
    "TrajLLMConfig",
    "TrajLLMOutput",
    "backbone_label",
    "build_model",
    "count_parameters",
    "count_trainable_parameters",
    "preset",
]
