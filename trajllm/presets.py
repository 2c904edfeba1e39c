"""The named presets ``tiny`` / ``small`` / ``paper``: one :class:`Preset` each, here only.

A preset is three things that go together:

- ``architecture``: :class:`~trajllm.config.TrajLLMConfig` values over its defaults (the
  paper's). Sizes follow the paper (Section V-A): hidden 128, one encoder layer, GPT-2 with
  LoRA rank 64 on Query and Key, three Mamba layers.
- ``training``: the training budget and optimizer defaults (:class:`TrainingDefaults`),
  which the harness's ``TrainingOptions`` fill its unset fields from.
- ``options``: model options beyond the paper that the preset turns on over its
  architecture, each adopted by a measured decision (``docs/decisions/``). They are part
  of a run's identity (:func:`identity_options`), so a run trained before a preset turned
  one on is never taken for a run of the preset as it is now.

``studies`` holds the fixed budgets of the harness's own studies (the demo, the metric
regression run) as training-option values, so no study keeps a default of its own.

This module imports no torch (``trajbench --help`` reads the preset names).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from trajbench.core.errors import ConfigError
from trajllm.config import TrajLLMConfig, check_config_keys, default_top_c


@dataclass(frozen=True)
class TrainingDefaults:
    """A preset's training budget (optimizer steps) and optimizer (AdamW) defaults."""

    steps: int
    batch_size: int
    lr: float
    weight_decay: float


@dataclass(frozen=True)
class Preset:
    """One named preset: architecture, training defaults, beyond-the-paper options."""

    name: str
    summary: str
    architecture: dict[str, Any]
    training: TrainingDefaults
    options: dict[str, Any] = field(default_factory=dict)
    studies: dict[str, dict[str, Any]] = field(default_factory=dict)

    def base_config(self) -> TrajLLMConfig:
        """The architecture without :attr:`options`: what :func:`identity_options` is
        measured from."""
        return TrajLLMConfig(**self.architecture)

    def model_config(self, **overrides: Any) -> TrajLLMConfig:
        """The preset's model (architecture and options) with ``overrides`` applied (None
        values are ignored). When ``num_modes`` is overridden and ``top_c`` is not,
        ``top_c`` follows :func:`~trajllm.config.default_top_c`."""
        check_config_keys(overrides)
        values = {**self.architecture, **self.options}
        values.update({k: v for k, v in overrides.items() if v is not None})
        if overrides.get("num_modes") is not None and "top_c" not in overrides:
            values["top_c"] = default_top_c(int(overrides["num_modes"]))
        return TrajLLMConfig(**values)

    def study(self, name: str) -> dict[str, Any]:
        """The training-option values of study ``name`` (``demo``, ``regress``)."""
        if name not in self.studies:
            raise ConfigError(f"preset {self.name!r} defines no {name!r} study budget")
        return dict(self.studies[name])


_PRESET_LIST = (
    Preset(
        name="tiny",
        summary="seconds on a CPU: the first 2 layers of the pretrained MiniLM, shipped offline",
        architecture=dict(
            hidden=32,
            num_heads=4,
            backbone="minilm",
            backbone_layers=2,
            lora_rank=4,
            lora_alpha=4.0,
            mamba_layers=1,
            mamba_state=8,
            latent_dim=8,
            dropout=0.0,
            # MiniLM's own 0.1, kept explicitly: measured better than 0 with the decoder
            # in the encoder's units (docs/decisions/003-model-fixes.md)
            backbone_dropout=0.1,
        ),  # fmt: skip
        # measured on the real nuScenes-mini scenes: the selection minADE_5 is best near
        # step 200 of 800 and flat after; docs/decisions/001-tiny-training-budget.md
        training=TrainingDefaults(steps=800, batch_size=16, lr=2e-3, weight_decay=0.01),
        # the mode prior and the trajectory anchor (rule written before the runs, met on
        # train_val at 10 % and 100 % of the data): docs/decisions/002-tiny-defaults.md
        options={"mode_prior": "constant_velocity", "trajectory_anchor": "constant_velocity"},
        studies={
            # 5 epochs of the 6 synthetic scenes' ~313 training samples
            "demo": dict(steps=200, batch_size=8, backbone="minilm", max_agents=16, max_lanes=48),
            # 4 epochs of the 313 training samples, one thread (trajbench.harness.regress)
            "regress": dict(steps=160, batch_size=8, max_agents=8, max_lanes=32, threads=1),
        },
    ),
    Preset(
        name="small",
        summary="minutes on a laptop: all 6 MiniLM layers",
        architecture=dict(
            hidden=64,
            num_heads=4,
            backbone="minilm",
            backbone_layers=None,
            lora_rank=16,
            lora_alpha=16.0,
            mamba_layers=2,
            mamba_state=16,
            latent_dim=16,
            dropout=0.1,
        ),  # fmt: skip
        training=TrainingDefaults(steps=4000, batch_size=32, lr=1e-3, weight_decay=0.01),
    ),
    Preset(
        name="paper",
        summary="the published setting: GPT-2, LoRA rank 64, 3 Mamba layers",
        architecture=dict(
            hidden=128,
            num_heads=8,
            encoder_layers=1,
            backbone="gpt2",
            backbone_layers=None,
            lora_rank=64,
            lora_alpha=64.0,
            mamba_layers=3,
            mamba_state=16,
            lane_scan="concat",
            latent_dim=16,
            dropout=0.1,
        ),  # fmt: skip
        # the paper's 50 epochs of batch 132 over nuScenes' 32,186 training samples:
        # 50 * ceil(32186 / 132) = 12,200 optimizer steps; AdamW lr 1e-3
        training=TrainingDefaults(steps=12_200, batch_size=132, lr=1e-3, weight_decay=0.01),
    ),
)

PRESETS: dict[str, Preset] = {p.name: p for p in _PRESET_LIST}
PRESET_NAMES: tuple[str, ...] = tuple(PRESETS)


def get_preset(name: str) -> Preset:
    """The preset called ``name``; a :class:`ConfigError` listing the presets otherwise."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {PRESET_NAMES}")
    return PRESETS[name]


def preset(name: str, **overrides: Any) -> TrajLLMConfig:
    """``get_preset(name).model_config(**overrides)``."""
    return get_preset(name).model_config(**overrides)


def preset_options(name: str) -> dict[str, Any]:
    """The beyond-the-paper options preset ``name`` turns on (``{}`` for ``paper``)."""
    return dict(get_preset(name).options)


def base_preset(name: str) -> TrajLLMConfig:
    """Preset ``name``'s architecture without its options."""
    return get_preset(name).base_config()


def identity_options(name: str, options: dict[str, Any]) -> dict[str, Any]:
    """What sets a run of preset ``name`` with model ``options`` apart from the preset's
    base: ``{**preset_options(name), **options}`` less every entry equal to the base
    value (sorted keys). The same model config always gives the same dict, whether a
    value came from the preset or from ``--model-option``; ``{}`` is the base itself."""
    base = base_preset(name)
    merged = {**preset_options(name), **dict(options)}
    check_config_keys(merged)
    return {k: merged[k] for k in sorted(merged) if getattr(base, k) != merged[k]}
