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
``baseline_constant_velocity/MR_endpoint_5``. Lower is better for all of them.

Tolerance. With ``b`` the baseline and ``m`` the measured value, and the baseline's
``tolerance`` = {``abs``, ``rel``} for that metric's kind (``distance`` in metres for
minADE / minFDE / Brier-minFDE, ``rate`` for miss rates)::

    allowed = abs + rel * |b|
    worse   iff m > b + allowed      -> exit status 1, a table of what got worse
    better  iff m < b - allowed      -> exit status 0, and a hint to run --update

The tolerance absorbs floating-point differences between machines and thread
counts (training runs with ``threads`` torch threads for that reason); a real change of
the model, the losses, the metrics, the converter or the data generator moves the
numbers by more. When the data itself changed (the converted manifest's fingerprint
differs from the baseline's) the report says so.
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
from trajbench import experiment, provenance
from trajbench.errors import ConfigError, DataError
from trajbench.run_record import RunRecord
from trajbench.schema import atomic_write_json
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
    """The regression run's own preset: ``tiny``, 320 steps of batch 8 (8 epochs of the
    313 training samples), 8 agents / 32 lane segments, 2 threads, no selection split
    (the last checkpoint is evaluated on ``val``)."""
    return TrainingOptions(
        preset="tiny",
        steps=320,
        batch_size=8,
        max_agents=8,
        max_lanes=32,
        threads=2,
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
    every metric by name."""
    start = time.perf_counter()
    previous_threads = torch.get_num_threads()
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    try:
        with tempfile.TemporaryDirectory(prefix="trajbench-regress-") as temporary:
            folder = Path(workdir) if workdir is not None else Path(temporary)
            folder.mkdir(parents=True, exist_ok=True)
            shards = make_data(config, folder)
            manifest = json.loads((shards / "manifest.json").read_text())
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
            from baselines import get_baseline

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
            details = {
                "val_samples": int(result["num_samples"]),
                "train_samples": RunRecord.read(run_dir).data["train_samples_used"],
            }
    finally:
        torch.set_num_threads(previous_threads)
    return Measurement(
        metrics, str(manifest.get("fingerprint", "")), time.perf_counter() - start, details
    )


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
