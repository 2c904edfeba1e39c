"""One plain dataclass configures the Traj-LLM architecture; the named presets are in
:mod:`trajllm.presets`.

Sizes follow the paper (Section V-A and the commented-out line of the seed): hidden 128,
one encoder layer, GPT-2 with LoRA rank 64 on Query and Key, three Mamba layers,
lane-loss weight lambda = 0.9. ``top_c`` follows LAformer
(2 candidate segments per future step for K = 5, 4 for K = 10).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from trajbench.core.errors import ConfigError

BACKBONES = ("gpt2", "minilm", "random-gpt2")
VARIANTS = ("full", "no_llm", "no_lora", "no_lane")
LANE_SCANS = ("concat", "per_step", "shared")
MODE_TARGETS = ("winner", "soft")
MODE_PRIORS = ("none", "constant_velocity")
TRAJECTORY_ANCHORS = ("none", "constant_velocity")
VARIANT_NAMES = {
    "full": "traj-llm",
    "no_llm": "traj-llm w/o LLM",
    "no_lora": "traj-llm w/o LoRA",
    "no_lane": "traj-llm w/o Lane",
}
# The ablation variants as the paper's Tables V / VI list them (rows in this order).
VARIANT_TABLE_ORDER = ("no_llm", "no_lora", "no_lane", "full")
# The display names the paper's tables use.
VARIANT_LABELS = {
    "full": "Traj-LLM",
    "no_llm": "w/o LLM",
    "no_lora": "w/o LoRA",
    "no_lane": "w/o Lane",
}
# Which components each variant keeps (what the model builds, not the paper's marks).
VARIANT_PARTS = {
    "full": {"llm": True, "lora": True, "lane": True},
    "no_llm": {"llm": False, "lora": False, "lane": True},
    "no_lora": {"llm": True, "lora": False, "lane": True},
    "no_lane": {"llm": True, "lora": True, "lane": False},
}


@dataclass
class TrajLLMConfig:
    """Every knob of the model architecture and its losses, with the paper's values by default.

    The optimizer and the budget are not here: they are the training options'
    (:class:`trajllm.presets.Preset` holds a preset's defaults for both).

    LoRA scaling is ``lora_alpha / lora_rank`` (1.0 for the defaults). ``lane_scan``
    chooses how the lane module (Mamba) reads the target and the lanes and how its
    scores depend on the future step t (details in :mod:`trajllm.lane`):

    - ``concat`` (default, paper): tokens ``[s_target ; f~_l]`` of width 2D, one scan per
      sample, F logits per lane from the scoring MLP. Matches Table III's sizes.
    - ``per_step``: one sequence ``[s_target + step_embedding[t], lanes...]`` per step t;
      F times the compute and memory.
    - ``shared``: one sequence ``[s_target, lanes...]``; the step embedding enters the
      scoring MLP. About the cost of ``concat`` (its L+1 scan pads to the next power of 2).

    The pure-PyTorch scan (mambapy) materialises [sequences, npo2(length), E*width, N]
    tensors; ``lane_checkpoint`` recomputes each Mamba layer in backward (on by
    default) so that training keeps one layer's scan tensors at a time. With a single
    Mamba layer (``tiny``) nothing is recomputed: one layer's tensors is what training
    keeps either way.

    Corrections and options measured in ``docs/decisions/003-model-fixes.md``:

    - ``backbone_dropout``: dropout inside the pretrained backbone (hidden states,
      attention probabilities, embeddings); None follows ``dropout``. The pretrained
      configs ship 0.1, which used to stay on whatever ``dropout`` said.
    - ``mode_target``: the mode classifier's target (see :mod:`trajllm.losses`):
      ``winner`` = cross-entropy on the winner k* (the paper's wording); ``soft`` =
      cross-entropy against ``softmax_k(-ADE_k / mode_temperature)`` (ADE in metres).
    - ``detach_mode_head``: the probability head reads the mode features detached, so
      the classification loss trains the head only and never the mode features.
    - ``mode_prior`` (beyond the paper; on in ``tiny``, off in ``small`` and ``paper``,
      see :class:`trajllm.presets.Preset`): ``constant_velocity``
      adds ``-beta * d_k`` to each mode's logit, with ``d_k`` the mean distance (in units
      of ``POSITION_SCALE``) between mode k's detached locations and the target's
      constant-velocity extrapolation, and ``beta = softplus(w) >= 0`` one learned scalar
      (see :mod:`trajllm.mode_prior`). One scalar cannot memorise the training scenes,
      which the head's MLP does (``docs/decisions/004-mode-head-diagnosis.md``).
    - ``trajectory_anchor`` (beyond the paper; on in ``tiny``, off in ``small`` and
      ``paper``, see :class:`trajllm.presets.Preset`):
      ``constant_velocity`` makes the decoder's locations residuals on the target's
      constant-velocity extrapolation, ``mu_{k,t} = c_t + S * sum_{u<=t} d_{k,u}`` (the
      same ``c`` as the mode prior), so an untrained model predicts about that
      extrapolation and training learns the departures from it. It adds no parameter.
    """

    # encoder
    hidden: int = 128
    num_heads: int = 8
    encoder_layers: int = 1
    # backbone (high-level interaction)
    backbone: str = "gpt2"
    backbone_path: str | None = None
    backbone_layers: int | None = None
    random_gpt2_layers: int = 12
    random_gpt2_width: int = 768
    random_gpt2_heads: int = 12
    lora_rank: int = 64
    lora_alpha: float = 64.0
    lora_dropout: float = 0.0
    # lane-aware probability learning (Mamba)
    mamba_layers: int = 3
    mamba_expand: int = 2
    mamba_state: int = 16
    mamba_conv: int = 4
    lane_scan: str = "concat"
    lane_checkpoint: bool = True
    top_c: int = 2
    # decoder
    num_modes: int = 5
    latent_dim: int = 16
    future_steps: int = 12
    history_steps: int = 5
    num_agent_types: int = 3
    dropout: float = 0.1
    backbone_dropout: float | None = None
    mode_target: str = "winner"
    mode_temperature: float = 1.0
    detach_mode_head: bool = False
    mode_prior: str = "none"
    trajectory_anchor: str = "none"
    # losses
    lane_loss_weight: float = 0.9
    variant: str = "full"
    # the seed of the initial weights (:func:`trajllm.model.build_model`)
    seed: int = 0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first invalid field."""
        if self.backbone not in BACKBONES:
            raise ConfigError(f"backbone must be one of {BACKBONES}, got {self.backbone!r}")
        if self.variant not in VARIANTS:
            raise ConfigError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.lane_scan not in LANE_SCANS:
            raise ConfigError(f"lane_scan must be one of {LANE_SCANS}, got {self.lane_scan!r}")
        positive = (
            "hidden", "num_heads", "encoder_layers", "lora_rank", "mamba_expand",
            "mamba_state", "mamba_conv", "top_c", "num_modes", "future_steps",
            "history_steps", "random_gpt2_layers",
            "random_gpt2_width", "random_gpt2_heads",
        )  # fmt: skip
        for name in positive:
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.mamba_layers < 0 or self.latent_dim < 0:
            raise ConfigError("mamba_layers and latent_dim must be >= 0")
        if self.hidden % self.num_heads:
            raise ConfigError(
                f"hidden ({self.hidden}) must be divisible by num_heads ({self.num_heads})"
            )
        if self.random_gpt2_width % self.random_gpt2_heads:
            raise ConfigError("random_gpt2_width must be divisible by random_gpt2_heads")
        if self.backbone_layers is not None and self.backbone_layers < 1:
            raise ConfigError(f"backbone_layers must be >= 1 or None, got {self.backbone_layers}")
        if not 0.0 <= self.dropout < 1.0 or not 0.0 <= self.lora_dropout < 1.0:
            raise ConfigError("dropout and lora_dropout must be in [0, 1)")
        if self.backbone_dropout is not None and not 0.0 <= self.backbone_dropout < 1.0:
            raise ConfigError(
                f"backbone_dropout must be in [0, 1) or None, got {self.backbone_dropout}"
            )
        if self.mode_target not in MODE_TARGETS:
            raise ConfigError(
                f"mode_target must be one of {MODE_TARGETS}, got {self.mode_target!r}"
            )
        if self.mode_prior not in MODE_PRIORS:
            raise ConfigError(f"mode_prior must be one of {MODE_PRIORS}, got {self.mode_prior!r}")
        if self.trajectory_anchor not in TRAJECTORY_ANCHORS:
            raise ConfigError(
                f"trajectory_anchor must be one of {TRAJECTORY_ANCHORS}, "
                f"got {self.trajectory_anchor!r}"
            )
        if not self.mode_temperature > 0.0:
            raise ConfigError(f"mode_temperature must be > 0 (metres), got {self.mode_temperature}")

    @property
    def name(self) -> str:
        return VARIANT_NAMES[self.variant]

    @property
    def uses_llm(self) -> bool:
        return VARIANT_PARTS[self.variant]["llm"]

    @property
    def uses_lora(self) -> bool:
        return VARIANT_PARTS[self.variant]["lora"]

    @property
    def uses_lane(self) -> bool:
        return VARIANT_PARTS[self.variant]["lane"]

    @property
    def effective_backbone_dropout(self) -> float:
        """The dropout probability set in every dropout of the backbone."""
        return self.dropout if self.backbone_dropout is None else self.backbone_dropout

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrajLLMConfig:
        """The config stored by :meth:`to_dict` (a missing field takes its default)."""
        check_config_keys(values)
        return cls(**values)


def check_config_keys(keys: Any) -> None:
    """ConfigError naming the keys that are not :class:`TrajLLMConfig` fields."""
    unknown = sorted(set(keys) - {f.name for f in fields(TrajLLMConfig)})
    if unknown:
        raise ConfigError(f"unknown Traj-LLM config keys: {unknown}")


def default_top_c(num_modes: int) -> int:
    """LAformer's candidate count: 2 segments per step for K <= 5, 4 for larger K."""
    return 2 if num_modes <= 5 else 4


def with_variant(config: TrajLLMConfig, variant: str) -> TrajLLMConfig:
    """A copy of ``config`` with another ablation variant."""
    return replace(config, variant=variant)
