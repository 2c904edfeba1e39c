"""The fixed settings of the regression check: :class:`RegressConfig` (the data, the
seeds and the :class:`~trajbench.harness.options.TrainingOptions` of the run), the
default floor tolerance, and the names of the checked metrics (:func:`checked_metrics`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from trajbench import leaderboards
from trajbench.core.errors import ConfigError
from trajbench.harness.options import NO_SELECTION, TrainingOptions, TrainingViews
from trajllm.presets import get_preset

BASELINE_FORMAT = 1
# Package data (``leaderboards/__init__.py``): the checkout's file in an editable install.
DEFAULT_BASELINE = leaderboards.data_dir() / "regression.json"
DEFAULT_TOLERANCE: dict[str, dict[str, float]] = {
    "distance": {"abs": 0.02, "rel": 0.01},  # metres
    "rate": {"abs": 0.03, "rel": 0.0},  # fraction of samples: one flip of 35 is 0.029
}
UPDATE_COMMAND = "trajbench regress --baseline {path} --update"
# z of the measured Traj-LLM tolerance z * sd * sqrt(2 / n) (:mod:`trajbench.harness.regress`)
SPREAD_Z = 3.0


def regress_training() -> TrainingOptions:
    """The regression run: the ``tiny`` preset's ``regress`` study (160 steps of batch 8,
    8 agents / 32 lane segments, 1 thread; :mod:`trajllm.presets`), no selection split
    (the last checkpoint is evaluated on ``val``)."""
    return TrainingOptions(
        preset="tiny",
        **get_preset("tiny").study("regress"),
        train_split="train",
        select_split=NO_SELECTION,
        report_split="val",
    )


@dataclass(frozen=True)
class RegressConfig(TrainingViews):
    """The fixed configuration of the regression run (kept small: about 40 CPU-s per
    seed): the data and the run, plus the :class:`TrainingOptions` it trains with
    (``preset``, ``threads`` and the caps read through
    :class:`~trajbench.harness.options.TrainingViews`). ``seeds``: the Traj-LLM runs of every
    check (their mean is checked); ``spread_seeds``: the runs of ``--update`` (they
    include ``seeds``), whose spread sets the Traj-LLM tolerance (:mod:`trajbench.harness.regress`)."""

    scenes: int = 6
    synth_seed: int = 0
    synth_version: str = "v1.0-trainval"
    variant: str = "full"
    k: int = 5
    seeds: tuple[int, ...] = (0, 1, 2)
    spread_seeds: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 7)
    fraction: float = 1.0
    baselines: tuple[str, ...] = ("constant_velocity", "lane_following")
    training: TrainingOptions = field(default_factory=regress_training)

    def __post_init__(self) -> None:
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"regression config: seeds {list(self.seeds)} must be distinct, >= 1")
        if len(set(self.spread_seeds)) != len(self.spread_seeds) or not set(self.seeds) <= set(
            self.spread_seeds
        ):
            raise ConfigError(
                f"regression config: spread_seeds {list(self.spread_seeds)} must be distinct "
                f"and include the seeds {list(self.seeds)}"
            )
        if len(self.spread_seeds) < 3:
            raise ConfigError(
                "regression config: a spread needs at least 3 spread_seeds, "
                f"got {list(self.spread_seeds)}"
            )

    @property
    def train_split(self) -> str:
        return str(self.training.train_split or "train")

    @property
    def val_split(self) -> str:
        """The evaluated split (the training options' report split)."""
        return str(self.training.report_split or "val")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> RegressConfig:
        """From ``to_dict``'s form."""
        data = dict(values)
        training = {**regress_training().to_dict(), **dict(data.pop("training", None) or {})}
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"regression config: unknown keys {unknown}")
        if "baselines" in data:
            data["baselines"] = tuple(data["baselines"])
        for key in ("seeds", "spread_seeds"):
            if key in data:
                data[key] = tuple(int(s) for s in data[key])
        return cls(**data, training=TrainingOptions.from_dict(training))

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        for key in ("baselines", "seeds", "spread_seeds"):
            data[key] = list(getattr(self, key))
        data["training"] = self.training.to_dict()
        return data


# What is checked (:mod:`trajbench.harness.regress`): names of metrics.METRIC_NAMES, at k = K.
CHECKED_METRICS: tuple[str, ...] = ("minADE", "minFDE", "brier_minFDE")


def checked_metrics(config: RegressConfig) -> tuple[str, ...]:
    """The names the check compares, sorted: ``<what>/<m>_K`` for ``m`` in
    :data:`CHECKED_METRICS` and ``<what>`` = ``trajllm_<variant>`` and every
    ``baseline_<name>``."""
    whats = [f"trajllm_{config.variant}", *(f"baseline_{b}" for b in config.baselines)]
    return tuple(sorted(f"{w}/{m}_{config.k}" for w in whats for m in CHECKED_METRICS))


def metric_kind(name: str) -> str:
    """``rate`` for miss rates, ``distance`` for the rest (ADE, FDE, Brier-minFDE)."""
    return "rate" if name.split("/")[-1].startswith("MR") else "distance"
