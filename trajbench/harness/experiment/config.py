"""A training run's configuration: :class:`RunConfig` (the per-run fields plus the
:class:`~trajbench.harness.options.TrainingOptions`) and the names it may take.

No torch here; the model factories are in :mod:`trajbench.harness.experiment.models` and the
checks of a config in :mod:`trajbench.harness.experiment.validation`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from trajbench.core.errors import ConfigError
from trajbench.harness import options as _training
from trajbench.harness.options import TrainingOptions, TrainingViews
from trajllm.config import VARIANTS

MODELS = ("trajllm", "lstm", "lstm_cv")
PRESETS = _training.PRESETS
LR_SCHEDULES = _training.LR_SCHEDULES
# RunConfig keys of config.json files written before TrainingOptions (read by from_dict)


@dataclass
class RunConfig(TrainingViews):
    """One training run: the per-run fields plus the :class:`TrainingOptions` it trains with.

    - ``model`` = ``trajllm`` (``variant`` picks the ablation) or ``lstm`` (the learned
      baseline, trained with the preset's hidden size).
    - ``fraction`` of the train split is used, a nested seeded subset
      (:func:`trajbench.data.nested_subset` with ``seed``).
    - ``top_c`` follows ``k`` (2 for K <= 5, 4 above) unless given.
    - ``training``: budget, optimizer, schedule, device, precision, caps and splits
      (:class:`trajbench.harness.options.TrainingOptions`; ``None`` fields come from its preset).

    ``to_dict`` / ``from_dict`` give config.json's ``run`` entry: the per-run fields and
    ``training`` as a nested dict. ``from_dict`` also takes the training options flat
    (``RunConfig.from_dict({"shards": s, "out": o, "steps": 40})``).
    """

    shards: str
    out: str
    model: str = "trajllm"
    variant: str = "full"
    k: int = 5
    fraction: float = 1.0
    seed: int = 0
    top_c: int | None = None
    training: TrainingOptions = field(default_factory=TrainingOptions)

    # read-only views of the training options that evaluation and tables read: preset,
    # device, threads, caps, backbone and splits are TrainingViews'
    @property
    def batch_size(self) -> int | None:
        """The batch size as given (None: the preset's; a sweep's ``batch_size`` is resolved)."""
        return self.training.batch_size

    def to_dict(self) -> dict[str, Any]:
        values = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "training"}
        values["training"] = self.training.to_dict()
        return values

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> RunConfig:
        own = {f.name for f in fields(cls)} - {"training"}
        data = dict(values)
        nested = dict(data.pop("training", None) or {})
        flat = {k: data.pop(k) for k in list(data) if k in _training.TRAINING_OPTION_NAMES}
        unknown = sorted(set(data) - own)
        if unknown:
            raise ConfigError(f"unknown run config keys: {unknown}")
        return cls(**data, training=TrainingOptions.from_dict({**nested, **flat}))


__all__ = ["LR_SCHEDULES", "MODELS", "PRESETS", "VARIANTS", "RunConfig"]
