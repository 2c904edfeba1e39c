"""The metric regression check: a fixed tiny run on fixed synthetic data, compared with
the committed baseline (``leaderboards/regression.json``).

What is measured (everything fixed by :class:`RegressConfig`, stored in the baseline):

1. a synthetic nuScenes-format dataroot (:mod:`converters.synthetic`, ``scenes`` scenes,
   ``synth_seed``) converted by the nuScenes converter into a temporary shard folder;
2. Traj-LLM (``variant``, K = ``k``, ``seed``) trained with ``training`` (a
   :class:`~trajbench.training.TrainingOptions`: preset, step budget, batch, caps...) on a
   nested ``fraction`` of its train split, then evaluated (last checkpoint) on its report
   split (``val_split``);
3. the non-learned ``baselines`` evaluated on the same ``val_split``.

Every metric is named ``<what>/<metric>``, e.g. ``trajllm_full/minADE_5`` or
``baseline_constant_velocity/minFDE_5``. Lower is better for all of them.

What is checked (:func:`checked_metrics`; the official definitions of
:mod:`trajbench.metrics`): only numbers that a planted regression moves past their
tolerance (``tests/test_regress.py`` plants one in the model and one in the baselines).

- Traj-LLM and each baseline: ``minADE_K``, ``minFDE_K``, ``brier_minFDE_K``.

Left out, with the values that show why (35 val samples; Traj-LLM after 8 / 160 / 320
steps, measured on 2026-12-15):

- ``MR_nuscenes`` everywhere and the baselines' ``MR_endpoint_K`` sit at or within one
  sample of 1.0 (1.0, 0.97 = 34 of 35), where a worse value cannot exceed ``baseline +
  tolerance``: they could never fail. On these intersection scenes a constant-velocity or
  lane-following endpoint is a median 22 m off, and a tiny model keeps all 12 steps of a
  mode within 2 m on one sample at most.
- Traj-LLM's ``MR_endpoint_K`` moves by about one sample per doubling of the budget
  (0.74 / 0.71 / 0.63): a model trained for 8 steps instead of 160 is within its
  tolerance (one sample, 0.029) of the baseline, so it cannot catch a broken training run.
- Traj-LLM's k = 1 numbers (most probable mode) do not improve with training at a
  CI-sized budget: minADE_1 6.32 / 7.64 / 6.23 m, minFDE_1 9.48 / 9.66 / 12.24 m. The mode
  probabilities have not learned yet, so a change moves these either way, and a broken
  training run reads as "better".

The miss-rate and top-1 code is checked by ``tests/test_metrics.py``. ``--update``
refuses a baseline with a checked miss rate that could never fail (:func:`unfailable`).

Tolerance. With ``b`` the baseline and ``m`` the measured value, and the baseline's
``tolerance`` = {``abs``, ``rel``} for that metric's kind (``distance`` in metres for
minADE / minFDE / Brier-minFDE, ``rate`` for miss rates)::

    allowed = abs + rel * |b|
    worse   iff m > b + allowed      -> exit status 1, a table of what got worse
    better  iff m < b - allowed      -> exit status 0, and a hint to run --update

The tolerance absorbs floating-point differences between machines (training runs with
``threads`` torch threads, one by default: a tiny model is fastest that way on a 2-core
machine, busy or not, and the sums are summed in one order); a real change of the model,
the losses, the metrics, the converter or the data generator moves the numbers by more.
When the data itself changed (the converted manifest's fingerprint differs from the
baseline's) the report says so.
"""

from __future__ import annotations

import json
import math
import platform
import tempfile
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import torch

import leaderboards
from baselines import get_baseline
from trajbench import experiment, provenance
from trajbench.errors import ConfigError, DataError
from trajbench.run_record import RunRecord
from trajbench.schema import atomic_write_json
from trajbench.schema.manifest import Manifest
from trajbench.sweep import evaluate_predictor, synthetic_shards
from trajbench.training import NO_SELECTION, TrainingOptions, TrainingViews

BASELINE_FORMAT = 1
# Package data (``leaderboards/__init__.py``): the checkout's file in an editable install.
DEFAULT_BASELINE = leaderboards.data_dir() / "regression.json"
DEFAULT_TOLERANCE: dict[str, dict[str, float]] = {
    "distance": {"abs": 0.02, "rel": 0.01},  # metres
    "rate": {"abs": 0.03, "rel": 0.0},  # fraction of samples: one flip of 35 is 0.029
}
UPDATE_COMMAND = "trajbench regress --baseline {path} --update"


def regress_training() -> TrainingOptions:
    """The regression run's own preset: ``tiny``, 160 steps of batch 8 (4 epochs of the
    313 training samples), 8 agents / 32 lane segments, 1 thread, no selection split
    (the last checkpoint is evaluated on ``val``)."""
    return TrainingOptions(
        preset="tiny",
        steps=160,
        batch_size=8,
        max_agents=8,
        max_lanes=32,
        threads=1,
        train_split="train",
        select_split=NO_SELECTION,
        report_split="val",
    )


# flat keys of baselines written before TrainingOptions, and where they go now
_LEGACY_TRAINING_KEYS = {
    "preset": "preset",
    "batch_size": "batch_size",
    "max_agents": "max_agents",
    "max_lanes": "max_lanes",
    "threads": "threads",
    "train_split": "train_split",
    "val_split": "report_split",
}


@dataclass(frozen=True)
class RegressConfig(TrainingViews):
    """The fixed configuration of the regression run (kept small: < 2 min on 2 cores):
    the data and the run, plus the :class:`TrainingOptions` it trains with (``preset``,
    ``threads`` and the caps read through :class:`~trajbench.training.TrainingViews`)."""

    scenes: int = 6
    synth_seed: int = 0
    synth_version: str = "v1.0-trainval"
    variant: str = "full"
    k: int = 5
    seed: int = 0
    fraction: float = 1.0
    baselines: tuple[str, ...] = ("constant_velocity", "lane_following")
    training: TrainingOptions = field(default_factory=regress_training)

    @property
    def train_split(self) -> str:
        return str(self.training.train_split or "train")

    @property
    def val_split(self) -> str:
        """The evaluated split (the training options' report split)."""
        return str(self.training.report_split or "val")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> RegressConfig:
        """From ``to_dict``'s form, or an older flat one (``epochs`` is dropped: the
        budget is ``training.steps``; the other training keys move into ``training``)."""
        data = dict(values)
        training = {**regress_training().to_dict(), **dict(data.pop("training", None) or {})}
        data.pop("epochs", None)
        for old, new in _LEGACY_TRAINING_KEYS.items():
            if old in data:
                training[new] = data.pop(old)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"regression config: unknown keys {unknown}")
        if "baselines" in data:
            data["baselines"] = tuple(data["baselines"])
        return cls(**data, training=TrainingOptions.from_dict(training))

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["baselines"] = list(self.baselines)
        data["training"] = self.training.to_dict()
        return data


# What is checked (module docstring): names of metrics.METRIC_NAMES, at k = K.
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


@dataclass
class Measurement:
    metrics: dict[str, float]
    data_fingerprint: str
    seconds: float
    details: dict[str, Any] = field(default_factory=dict)


def make_data(config: RegressConfig, folder: Path) -> Path:
    """Synthesize the dataroot and convert the two splits; returns the shard folder
    (:func:`trajbench.sweep.synthetic_shards`)."""
    from converters.synthetic import SynthConfig

    return synthetic_shards(
        folder,
        SynthConfig(scenes=config.scenes, seed=config.synth_seed, version=config.synth_version),
        (config.train_split, config.val_split),
    )


def measure(
    config: RegressConfig, workdir: Path | None = None, progress: bool = False
) -> Measurement:
    """Run the fixed configuration (in ``workdir``, else a temporary folder) and return
    the checked metrics (:func:`checked_metrics`) by name."""
    start = time.perf_counter()
    previous_threads = torch.get_num_threads()
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    try:
        with tempfile.TemporaryDirectory(prefix="trajbench-regress-") as temporary:
            folder = Path(workdir) if workdir is not None else Path(temporary)
            folder.mkdir(parents=True, exist_ok=True)
            shards = make_data(config, folder)
            manifest = Manifest.read(shards)
            run = experiment.RunConfig(
                shards=str(shards),
                out=str(folder / "run"),
                variant=config.variant,
                k=config.k,
                fraction=config.fraction,
                seed=config.seed,
                training=config.training,
            )
            run_dir = experiment.train(run, resume=True, progress=progress)
            result = experiment.evaluate(run_dir, split=config.val_split)
            metrics: dict[str, float] = {}
            prefix = f"trajllm_{config.variant}"
            for name, value in result["metrics"].items():
                metrics[f"{prefix}/{name}"] = float(value)
            for name in config.baselines:
                values = evaluate_predictor(
                    get_baseline(name),
                    shards,
                    config.val_split,
                    config.k,
                    max_agents=config.training.max_agents,
                    max_lanes=config.training.max_lanes,
                )
                for metric, value in values.items():  # the names of metrics.METRIC_NAMES
                    metrics[f"baseline_{name}/{metric}_{config.k}"] = float(value)
            wanted = checked_metrics(config)
            absent = sorted(set(wanted) - set(metrics))
            if absent:
                raise DataError(f"{run_dir}: the evaluation gave no {absent}")
            metrics = {name: metrics[name] for name in wanted}
            details = {
                "val_samples": int(result["num_samples"]),
                "train_samples": RunRecord.read(run_dir).data["train_samples_used"],
            }
    finally:
        torch.set_num_threads(previous_threads)
    return Measurement(metrics, manifest.fingerprint or "", time.perf_counter() - start, details)


@dataclass
class Comparison:
    name: str
    baseline: float | None
    measured: float | None
    allowed: float
    status: str  # ok | worse | better | missing | new

    @property
    def change(self) -> float | None:
        if self.baseline is None or self.measured is None:
            return None
        return self.measured - self.baseline


def compare(measured: Mapping[str, float], baseline: Mapping[str, Any]) -> list[Comparison]:
    """Every metric of the baseline against the measurement (see the module docstring)."""
    tolerance = {**DEFAULT_TOLERANCE, **baseline.get("tolerance", {})}
    expected: Mapping[str, float] = baseline["metrics"]
    out: list[Comparison] = []
    for name in sorted(set(expected) | set(measured)):
        limits = tolerance[metric_kind(name)]
        b = expected.get(name)
        m = measured.get(name)
        allowed = float(limits["abs"]) + float(limits["rel"]) * abs(b if b is not None else 0.0)
        if b is None:
            status = "new"
        elif m is None or not math.isfinite(m):
            status = "missing"
        elif m > b + allowed:
            status = "worse"
        elif m < b - allowed:
            status = "better"
        else:
            status = "ok"
        out.append(Comparison(name, b, m, allowed, status))
    return out


def unfailable(metrics: Mapping[str, float], tolerance: Mapping[str, Any]) -> list[str]:
    """The miss rates (fractions, at most 1) that could never be ``worse``: those with
    ``b + allowed >= 1``, a baseline at or within its tolerance of the bound."""
    limits = {**DEFAULT_TOLERANCE, **tolerance}["rate"]
    return sorted(
        name
        for name, b in metrics.items()
        if metric_kind(name) == "rate"
        and b + float(limits["abs"]) + float(limits["rel"]) * abs(b) >= 1.0
    )


def failed(comparisons: list[Comparison]) -> bool:
    return any(c.status in ("worse", "missing") for c in comparisons)


def load_baseline(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(
            f"regression baseline {path} not found; create it with "
            f"{UPDATE_COMMAND.format(path=path)}"
        )
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except ValueError as error:
        raise DataError(f"{path}: not valid JSON ({error})") from None
    if data.get("format") != BASELINE_FORMAT or not isinstance(data.get("metrics"), dict):
        raise DataError(
            f"{path}: not a trajbench regression baseline (format {BASELINE_FORMAT} with 'metrics')"
        )
    return data


def baseline_payload(
    config: RegressConfig, measurement: Measurement, previous: Mapping[str, Any] | None
) -> dict[str, Any]:
    """The JSON written by ``--update``: config, tolerance (kept from the previous file),
    metrics and where they came from."""
    tolerance = (
        dict(previous.get("tolerance", DEFAULT_TOLERANCE)) if previous else dict(DEFAULT_TOLERANCE)
    )
    stuck = unfailable(measurement.metrics, tolerance)
    if stuck:
        raise ConfigError(
            f"regression baseline: {stuck} sit within their tolerance of 1.0 and could never "
            "fail; change the settings or leave them out of the check (trajbench/regress.py)"
        )
    return {
        "format": BASELINE_FORMAT,
        "description": "Metric regression baseline of `trajbench regress`: a fixed tiny Traj-LLM run and "
        "baselines on fixed seeded synthetic data. Lower is better for every metric; a "
        "metric regresses when measured > baseline + abs + rel * |baseline| (tolerance by "
        "kind: distance in metres, rate as a fraction).",
        "config": config.to_dict(),
        "tolerance": tolerance,
        "data_fingerprint": measurement.data_fingerprint,
        "metrics": dict(sorted(measurement.metrics.items())),
        "produced_by": {
            "command": UPDATE_COMMAND.format(path="leaderboards/regression.json"),
            "commit": provenance.git_commit(),
            "date": provenance.utc_now(),
            "seconds": round(measurement.seconds, 1),
            "torch": torch.__version__,
            "python": platform.python_version(),
            "platform": platform.platform(),
            "threads": config.threads,
            **measurement.details,
        },
    }


def write_baseline(path: Path, payload: Mapping[str, Any]) -> None:
    atomic_write_json(path, payload)


def render(comparisons: list[Comparison], only: tuple[str, ...] | None = None) -> str:
    """A plain-text table: metric, baseline, measured, change, allowed, status."""
    rows = [c for c in comparisons if only is None or c.status in only]
    header = ("metric", "baseline", "measured", "change", "allowed", "status")

    def number(value: float | None, sign: bool = False) -> str:
        if value is None:
            return "-"
        return f"{value:+.4f}" if sign else f"{value:.4f}"

    cells = [header] + [
        (
            c.name,
            number(c.baseline),
            number(c.measured),
            number(c.change, True),
            f"±{c.allowed:.4f}",
            c.status.upper() if c.status in ("worse", "missing") else c.status,
        )
        for c in rows
    ]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = [
        "  ".join(
            v.ljust(w) if i == 0 else v.rjust(w)
            for i, (v, w) in enumerate(zip(r, widths, strict=True))
        )
        for r in cells
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
