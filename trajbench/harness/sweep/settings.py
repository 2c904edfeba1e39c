"""What a sweep is made of: its settings (:class:`SweepSettings`), the runs it plans
(:class:`RunSpec`) and their results (:class:`RunResult`), the few-shot ratio parser,
and the names its tables use (variants from :mod:`trajllm.config`, metrics from
:mod:`trajbench.eval.metrics`)."""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from trajbench.core.errors import ConfigError
from trajbench.core.io import MAX_SEED
from trajbench.eval.metrics import METRIC_NAMES
from trajbench.harness.options import Splits, TrainingOptions, TrainingViews
from trajbench.harness.options import resolve_splits as _resolve_run_splits
from trajbench.harness.sweep.model_options import check_model_options, identity_suffix
from trajbench.schema import split_row_count
from trajllm.config import VARIANT_LABELS, VARIANT_PARTS, VARIANT_TABLE_ORDER
from trajllm.presets import identity_options

# Paper order of Tables V / VI (the labels and parts are trajllm.config's).
VARIANTS = VARIANT_TABLE_ORDER
# The learned baselines a sweep can train (trajbench.harness.experiment's model names), their
# table labels, and the ones an ablation trains unless told otherwise. ``lstm_cv`` is the
# LSTM with the constant-velocity trajectory anchor: the control for Traj-LLM's
# trajectory_anchor=constant_velocity (tiny's default; ``ablate --lstm-cv``).
LEARNED_BASELINES = ("lstm", "lstm_cv")
LEARNED_BASELINE_LABELS = {
    "lstm": "LSTM (baseline, learned)",
    "lstm_cv": "LSTM + CV anchor (baseline, learned)",
}
DEFAULT_LEARNED_BASELINES = ("lstm",)
# Metric names as trajbench.eval.metrics writes them, each at k = 1 and k = K ("{name}_{k}");
# the two miss rates always under their own names, never a bare "MR".
METRICS = METRIC_NAMES
# SweepSettings.report_checkpoint values, and the run subfolder of "last" evaluations.
REPORT_CHECKPOINTS = ("selected", "last")
LAST_EVAL_DIR = "eval-last"
# Off-road values carried along when an evaluation has them.
_OFFROAD_KEYS = ("offroad_rate", "offroad_floor")


# ------------------------------------------------------------------------ parsing


MAX_RATIOS = 1000  # few-shot ratios of one range (each is a training run per K and seed)


def parse_ratios(text: str, step: float | None = None) -> tuple[float, ...]:
    """Few-shot ratios from ``"0.1..0.5"`` (with ``step``, default 0.1; both ends
    included) or a comma list ``"0.1,0.25,0.5"``. Every ratio must lie in (0, 1].

    Raises :class:`ConfigError` for malformed text, a ratio <= 0 or > 1, an empty
    range (start > end), a step <= 0, or duplicates.
    """
    raw = text.strip()
    if not raw:
        raise ConfigError("--ratios is empty; give e.g. 0.1..0.5 or 0.1,0.25,0.5")

    def number(token: str) -> float:
        try:
            value = float(token)
        except ValueError:
            raise ConfigError(f"--ratios: {token!r} is not a number (in {text!r})") from None
        if not math.isfinite(value):
            raise ConfigError(f"--ratios: {token!r} is not a finite number")
        return value

    if ".." in raw:
        parts = raw.split("..")
        if len(parts) != 2 or not parts[0].strip() or not parts[1].strip():
            raise ConfigError(
                f"--ratios: malformed range {text!r}; expected START..END, e.g. 0.1..0.5"
            )
        start, end = number(parts[0]), number(parts[1])
        step = 0.1 if step is None else float(step)
        if not (math.isfinite(step) and step > 0):
            raise ConfigError(f"--step must be > 0, got {step}")
        if start > end:
            raise ConfigError(f"--ratios: empty range {text!r} (start {start} > end {end})")
        span = (end - start) / step
        if span + 1 > MAX_RATIOS:
            raise ConfigError(
                f"--ratios {text!r} with --step {step:g} gives {span + 1:.3g} ratios, more than "
                f"the limit of {MAX_RATIOS}"
            )
        count = math.floor(span + 1e-9) + 1
        ratios = [round(start + i * step, 10) for i in range(count)]
    else:
        if step is not None:
            raise ConfigError("--step only applies to a range START..END, not to a list")
        tokens = [t.strip() for t in raw.split(",")]
        if any(not t for t in tokens):
            raise ConfigError(f"--ratios: empty item in {text!r}")
        ratios = [number(t) for t in tokens]
    for ratio in ratios:
        if not 0.0 < ratio <= 1.0:
            raise ConfigError(
                f"--ratios: {ratio:g} is outside (0, 1]; a ratio is a fraction of the training split"
            )
    if len(set(ratios)) != len(ratios):
        raise ConfigError(f"--ratios: duplicate ratios in {text!r}")
    return tuple(ratios)


def _check_positive_ints(name: str, values: Sequence[int], minimum: int = 1) -> tuple[int, ...]:
    if not values:
        raise ConfigError(f"{name}: give at least one value")
    for v in values:
        if int(v) != v or not minimum <= v <= MAX_SEED:
            raise ConfigError(f"{name}: {v} is not an integer in {minimum}..{MAX_SEED}")
    if len(set(values)) != len(values):
        raise ConfigError(f"{name}: duplicate values {list(values)}")
    return tuple(int(v) for v in values)


@dataclass
class SweepSettings(TrainingViews):
    """What every run of a sweep shares: the data, the output folder, K and seeds, the
    parallelism, and one :class:`~trajbench.harness.options.TrainingOptions` for every run
    (``None`` fields: the preset's values). The read-only properties are views of
    ``training`` (:class:`~trajbench.harness.options.TrainingViews`; ``steps`` and ``batch_size``
    resolved, ``val_split`` is the report split)."""

    shards: Path
    out: Path
    training: TrainingOptions = field(default_factory=TrainingOptions)
    ks: tuple[int, ...] = (5, 10)
    seeds: tuple[int, ...] = (0,)
    jobs: int = 1
    progress: bool = True
    # Which checkpoint of each run the tables report: "selected" (best on the selection
    # split; the last one where a run has none) or "last" (every run's final step, the
    # selection split's curve still recorded). A reporting choice: not part of the runs'
    # identity (:meth:`fingerprint`), so the same runs can be reported either way.
    report_checkpoint: str = "selected"
    # The tables' columns in Markdown, CSV and LaTeX: "full", "paper" or a comma list of
    # keys (trajbench.report.render.select_columns); a reporting choice, not identity.
    columns: str = "full"

    @property
    def steps(self) -> int:
        """The full-data step budget (the preset's when not given)."""
        return int(self.training.resolved().steps or 0)

    @property
    def batch_size(self) -> int:
        """The batch size, resolved (the preset's when not given; a run's is as given)."""
        return int(self.training.resolved().batch_size or 0)

    @property
    def val_split(self) -> str | None:
        """The split the tables report (= ``report_split``)."""
        return self.training.report_split

    def validate(self) -> None:
        self.ks = _check_positive_ints("--k", self.ks)
        self.seeds = _check_positive_ints("--seeds", self.seeds, minimum=0)
        if self.jobs < 1:
            raise ConfigError(f"--jobs must be >= 1, got {self.jobs}")
        if self.report_checkpoint not in REPORT_CHECKPOINTS:
            raise ConfigError(
                f"--report-checkpoint must be one of {', '.join(REPORT_CHECKPOINTS)}, "
                f"got {self.report_checkpoint!r}"
            )
        self.training.validate()
        self.training = replace(
            self.training,
            model_options=check_model_options(self.training.model_options, self.preset),
        )
        if not Path(self.shards).is_dir():
            raise ConfigError(f"--shards {self.shards}: no such folder")

    def fingerprint(self) -> str:
        """Short hash of the settings that change what a run learns: the data folder and
        every training option but those of :data:`~trajbench.harness.options.NOT_LEARNED` (device,
        threads, compile, the report split; :meth:`TrainingOptions.learning_key`), preset
        values resolved, caps included.

        The Traj-LLM model options are left out: they are in the Traj-LLM runs' names
        (:func:`run_name`), so the baselines' runs (the LSTM) keep their folder, and a
        sweep without model options has the hash it had before they existed."""
        key = {
            "shards": str(Path(self.shards).resolve()),
            **self.training.resolved().learning_key(),
        }
        key.pop("model_options", None)
        return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]

    def runs_dir(self) -> Path:
        return Path(self.out) / "runs" / f"{self.preset}-{self.fingerprint()}"


@dataclass(frozen=True)
class RunSpec:
    """One training run: model (``trajllm`` | ``lstm``), variant, K, data fraction, seed."""

    model: str
    variant: str
    k: int
    fraction: float
    seed: int
    steps: int | None = None  # optimizer steps; None: the sweep's full-data budget

    @property
    def name(self) -> str:
        model = self.model.replace(":", ".")  # a plug-in's package.module:factory
        name = f"{model}-{self.variant}-k{self.k}-f{self.fraction:g}-s{self.seed}"
        return name if self.steps is None else f"{name}-n{self.steps}"


@dataclass
class RunResult:
    """One finished and evaluated run.

    ``metrics``: ``{name}_{k}`` for every name of :data:`METRICS` and k in {1, K}, plus
    ``offroad_rate`` / ``offroad_floor`` when the evaluation had maps. ``per_sample``:
    the run's ``per_sample_<split>.parquet`` (None when the evaluation wrote none).
    ``converged`` / ``selection_split``: as the run recorded them
    (:func:`trajbench.report.tables.run_details`; ``selection_split`` is None when the last
    checkpoint is reported); ``report_split``: the split evaluated; ``checkpoint``:
    ``"selected"`` or ``"last"``."""

    spec: RunSpec
    run_dir: str
    metrics: dict[str, float]
    reused: bool
    trainable_parameters: int | None = None
    per_sample: str | None = None
    converged: bool | str | None = None  # or report.tables.TOO_SHORT
    selection_split: str | None = None
    report_split: str | None = None
    checkpoint: str = "selected"  # SweepSettings.report_checkpoint of the evaluation
    # scene-fold cross-validation (trajbench.harness.sweep.folds): the fold's index and
    # its scenes ("report a b; select c; train d e f"); None outside a fold sweep
    fold: int | None = None
    fold_scenes: str | None = None


def run_name(spec: RunSpec, settings: SweepSettings) -> str:
    """The run's folder name under :meth:`SweepSettings.runs_dir`: ``spec.name``, plus
    the :func:`~trajbench.harness.sweep.model_options.identity_suffix` of a Traj-LLM run's
    :func:`~trajllm.config.identity_options` (``trajllm-full-k5-f1-s0-mo1a2b3c4d``): the
    preset's own options and ``--model-option`` together, less values equal to the
    preset's base, so a run is found again under the same name whichever way its config
    was reached, and no suffix only for the base config."""
    if spec.model != "trajllm":
        return spec.name
    options = identity_options(settings.preset, settings.training.model_options)
    return spec.name + identity_suffix(options)


def resolve_splits(settings: SweepSettings) -> Splits:
    """The sweep's train / selection / report splits
    (:func:`trajbench.harness.options.resolve_splits`: defaults, and a missing or overlapping
    selection split is a ConfigError before any run)."""
    return _resolve_run_splits(Path(settings.shards), settings.training)


def split_size(shards: Path, split: str) -> int:
    """Number of samples in a split, from the Parquet footers (no data read), checked
    against the manifest (:func:`trajbench.schema.split_row_count`)."""
    return split_row_count(Path(shards), split)


__all__ = [
    "LAST_EVAL_DIR",
    "DEFAULT_LEARNED_BASELINES",
    "LEARNED_BASELINES",
    "LEARNED_BASELINE_LABELS",
    "METRICS",
    "REPORT_CHECKPOINTS",
    "VARIANTS",
    "VARIANT_LABELS",
    "VARIANT_PARTS",
    "RunResult",
    "RunSpec",
    "SweepSettings",
    "parse_ratios",
    "resolve_splits",
    "run_name",
    "split_size",
]
