"""The metric regression check: a fixed tiny run on fixed synthetic data, compared with
the committed baseline (``leaderboards/regression.json``).

What is measured (everything fixed by :class:`RegressConfig`, stored in the baseline):

1. a synthetic nuScenes-format dataroot (:mod:`converters.synthetic`, ``scenes`` scenes,
   ``synth_seed``) converted by the nuScenes converter into a temporary shard folder;
2. Traj-LLM (``variant``, K = ``k``) trained once per seed in ``seeds`` with ``training``
   (a :class:`~trajbench.harness.options.TrainingOptions`: preset, step budget, batch, caps...)
   on a nested ``fraction`` of its train split, each run evaluated (last checkpoint) on
   its report split (``val_split``);
3. the non-learned ``baselines`` evaluated on the same ``val_split``.

Every metric is named ``<what>/<metric>``, e.g. ``trajllm_full/minADE_5`` or
``baseline_constant_velocity/minFDE_5``. Lower is better for all of them.

What is checked (:func:`checked_metrics`; the official definitions of
:mod:`trajbench.eval.metrics`): only numbers that a planted regression moves past their
tolerance (``tests/test_regress.py`` plants one in the model and one in the baselines).

- Traj-LLM and each baseline: ``minADE_K``, ``minFDE_K``, ``brier_minFDE_K``.
- Traj-LLM's value is the mean over the ``n`` check seeds (:func:`seed_mean`):
  ``m = (1/n) * sum_s m_s``; the per-seed values are stored in the baseline
  (``per_seed``). The baselines are deterministic: one evaluation, exact numbers.

Why several seeds: a Traj-LLM run is chaotic in float round-off. The same code with
``--threads 2`` instead of 1 (another summation order, nothing else) moved one seed's
minFDE_5 by 0.16 m, and round-off-neutral code changes moved minADE_5 from 2.36 to
3.17 m. Such a change acts on the run like a change of seed, so one seed's number can
only be checked to within the seed-to-seed spread, which is far above a fixed 2 cm.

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

Tolerance. With ``b`` the baseline and ``m`` the measured value, the fixed floor
``abs + rel * |b|`` from the baseline's ``tolerance`` = {``abs``, ``rel``} for that
metric's kind (``distance`` in metres for minADE / minFDE / Brier-minFDE, ``rate`` for
miss rates), and, for Traj-LLM's metrics only, the spread term measured at ``--update``
(:func:`spread_tolerance`, stored in the baseline's ``spread``)::

    sd      = sample standard deviation (ddof 1) of the per-seed values over the
              S = len(spread_seeds) seeds trained at --update (they include the n check
              seeds; the others are trained at record time only)
    allowed = abs + rel * |b|                               (baselines: exact numbers)
    allowed = max(abs + rel * |b|, z * sd * sqrt(2 / n))    (Traj-LLM, z = 3, n = len(seeds))
    worse   iff m > b + allowed      -> exit status 1, a table of what got worse
    better  iff m < b - allowed      -> exit status 0, and a hint to run --update

``sqrt(2 / n)``: a round-off change gives a fresh mean of n seeds, and the difference of
two independent means of n has the standard deviation ``sd * sqrt(2 / n)``. With z = 3 a
pure round-off change fails one metric with probability 0.13 % if ``sd`` were exact, and
about 1 % (Student t, S - 1 = 7 degrees of freedom) with ``sd`` estimated from 8 seeds.
A real regression of ``d`` metres is caught with probability about
``Phi((d - allowed) / (sd * sqrt(2 / n)))``: one half at ``d = allowed``, 98 % at
``d = allowed * 5 / 3``. So ``allowed`` is the smallest change the check claims to detect.

The floor absorbs floating-point differences between machines for the exact numbers
(training runs with ``threads`` torch threads, one by default: a tiny model is fastest
that way on a 2-core machine, busy or not); a real change of the baselines, the metrics,
the converter or the data generator moves the numbers by more. When the data itself
changed (the converted manifest's fingerprint differs from the baseline's) the report
says so.

Baseline format (:data:`BASELINE_FORMAT` = 1): ``config`` (with ``seeds`` and
``spread_seeds``), ``tolerance`` (the floor), ``spread`` (``z``, ``n``, ``seeds``, ``sd``
and ``allowed`` by metric), ``metrics`` (Traj-LLM: the mean over ``seeds``), ``per_seed``
(every spread seed's Traj-LLM values).
"""

from __future__ import annotations

import contextlib
import math
import platform
import statistics
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import torch

import leaderboards
from baselines import get_baseline
from trajbench.core.errors import ConfigError, DataError
from trajbench.core.io import output_lock, read_json
from trajbench.eval import provenance
from trajbench.eval.run_record import RunRecord
from trajbench.harness import experiment
from trajbench.harness.baseline_check import check_baseline
from trajbench.harness.options import NO_SELECTION, TrainingOptions, TrainingViews
from trajbench.harness.sweep import evaluate_predictor, synthetic_shards
from trajbench.schema import atomic_write_json
from trajbench.schema.manifest import Manifest
from trajllm.presets import get_preset, identity_options

BASELINE_FORMAT = 1
# Package data (``leaderboards/__init__.py``): the checkout's file in an editable install.
DEFAULT_BASELINE = leaderboards.data_dir() / "regression.json"
DEFAULT_TOLERANCE: dict[str, dict[str, float]] = {
    "distance": {"abs": 0.02, "rel": 0.01},  # metres
    "rate": {"abs": 0.03, "rel": 0.0},  # fraction of samples: one flip of 35 is 0.029
}
UPDATE_COMMAND = "trajbench regress --baseline {path} --update"
# z of the measured Traj-LLM tolerance z * sd * sqrt(2 / n) (module docstring)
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
    include ``seeds``), whose spread sets the Traj-LLM tolerance (module docstring)."""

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
    """The checked metrics (Traj-LLM's: the mean over the config's ``seeds``), and every
    trained seed's Traj-LLM values in ``per_seed`` (seed -> name -> value)."""

    metrics: dict[str, float]
    data_fingerprint: str
    seconds: float
    details: dict[str, Any] = field(default_factory=dict)
    per_seed: dict[int, dict[str, float]] = field(default_factory=dict)


def seed_mean(
    per_seed: Mapping[int, Mapping[str, float]], seeds: Sequence[int]
) -> dict[str, float]:
    """``m = (1/n) * sum_s m_s`` by metric over ``seeds`` (n of them; every seed must have
    every metric of the first)."""
    if not seeds:
        raise ConfigError("regression: a mean over no seeds")
    absent = [s for s in seeds if s not in per_seed]
    if absent:
        raise DataError(f"regression: no measurement for seeds {absent}")
    names = sorted(per_seed[seeds[0]])
    for s in seeds:
        if sorted(per_seed[s]) != names:
            raise DataError(f"regression: seed {s} has metrics {sorted(per_seed[s])}, not {names}")
    return {name: math.fsum(per_seed[s][name] for s in seeds) / len(seeds) for name in names}


def spread_tolerance(
    per_seed: Mapping[int, Mapping[str, float]],
    spread_seeds: Sequence[int],
    n: int,
    z: float = SPREAD_Z,
) -> dict[str, Any]:
    """The measured Traj-LLM tolerance (module docstring): by metric, ``sd`` = the sample
    standard deviation (ddof 1) over ``spread_seeds`` and ``allowed`` = ``z * sd *
    sqrt(2 / n)``, the bound on the change of a mean of ``n`` seeds that a pure round-off
    change (a change of seed, on a chaotic run) exceeds with probability ~P(Z > z). The
    fixed floor is applied on top by :func:`compare`."""
    if len(spread_seeds) < 3 or n < 1:
        raise ConfigError(f"regression: a spread needs >= 3 seeds and n >= 1, got {spread_seeds}")
    seeds = list(spread_seeds)
    names = sorted(seed_mean(per_seed, seeds))
    sd = {name: statistics.stdev(per_seed[s][name] for s in seeds) for name in names}
    factor = z * math.sqrt(2.0 / n)
    return {
        "formula": "allowed = max(abs + rel * |b|, z * sd * sqrt(2 / n)); sd over seeds (ddof 1)",
        "z": z,
        "n": n,
        "seeds": seeds,
        "sd": sd,
        "allowed": {name: factor * value for name, value in sd.items()},
    }


def make_data(config: RegressConfig, folder: Path, reuse: bool = False) -> Path:
    """Synthesize the dataroot and convert the two splits; returns the shard folder
    (:func:`trajbench.harness.sweep.synthetic_shards`; ``reuse``: keep what a run with
    the same data settings left in ``folder``)."""
    from converters.synthetic import SynthConfig

    return synthetic_shards(
        folder,
        SynthConfig(scenes=config.scenes, seed=config.synth_seed, version=config.synth_version),
        (config.train_split, config.val_split),
        reuse=reuse,
    )


def measure(
    config: RegressConfig,
    workdir: Path | None = None,
    progress: bool = False,
    seeds: Sequence[int] | None = None,
    on_seed: Callable[[int, Mapping[str, float], float], None] | None = None,
) -> Measurement:
    """Run the fixed configuration (in ``workdir``, else a temporary folder): the data
    once, Traj-LLM once per seed in ``seeds`` (default ``config.seeds``; they must include
    ``config.seeds``), the baselines once. Returns the checked metrics
    (:func:`checked_metrics`) by name, Traj-LLM's the mean over ``config.seeds``
    (:func:`seed_mean`), and every trained seed's in ``per_seed``. ``on_seed(seed,
    metrics, seconds)`` is called after each seed's run."""
    trained = list(config.seeds if seeds is None else seeds)
    if not set(config.seeds) <= set(trained) or len(set(trained)) != len(trained):
        raise ConfigError(
            f"regression: seeds {trained} must be distinct and include {config.seeds}"
        )
    start = time.perf_counter()
    previous_threads = torch.get_num_threads()
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    try:
        with contextlib.ExitStack() as stack:
            temporary = stack.enter_context(
                tempfile.TemporaryDirectory(prefix="trajbench-regress-")
            )
            folder = Path(workdir) if workdir is not None else Path(temporary)
            if workdir is not None:  # one regress per --workdir; a second run reuses its data
                stack.enter_context(output_lock(folder, "regress"))
            try:
                shards = make_data(config, folder, reuse=workdir is not None)
            except ConfigError as error:
                raise ConfigError(
                    f"{error} (regress: use another --workdir or delete it)"
                ) from None
            manifest = Manifest.read(shards)
            wanted = checked_metrics(config)
            prefix = f"trajllm_{config.variant}"
            mine = [n for n in wanted if n.startswith(f"{prefix}/")]
            per_seed: dict[int, dict[str, float]] = {}
            details: dict[str, Any] = {}
            for seed in trained:
                seed_start = time.perf_counter()
                run = experiment.RunConfig(
                    shards=str(shards),
                    out=str(folder / f"run-seed{seed}"),
                    variant=config.variant,
                    k=config.k,
                    fraction=config.fraction,
                    seed=seed,
                    training=config.training,
                )
                run_dir = experiment.train(run, resume=True, progress=progress)
                result = experiment.evaluate(run_dir, split=config.val_split)
                values = {f"{prefix}/{n}": float(v) for n, v in result["metrics"].items()}
                absent = sorted(set(mine) - set(values))
                if absent:
                    raise DataError(f"{run_dir}: the evaluation gave no {absent}")
                per_seed[seed] = {n: values[n] for n in mine}
                details.setdefault("val_samples", int(result["num_samples"]))
                details.setdefault(
                    "train_samples", RunRecord.read(run_dir).data["train_samples_used"]
                )
                if on_seed is not None:
                    on_seed(seed, per_seed[seed], time.perf_counter() - seed_start)
            metrics: dict[str, float] = seed_mean(per_seed, list(config.seeds))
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
            absent = sorted(set(wanted) - set(metrics))
            if absent:
                raise DataError(f"{shards}: the baselines' evaluation gave no {absent}")
            metrics = {name: metrics[name] for name in wanted}
    finally:
        torch.set_num_threads(previous_threads)
    seconds = time.perf_counter() - start
    return Measurement(metrics, manifest.fingerprint or "", seconds, details, per_seed)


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
    """Every metric of the baseline against the measurement (see the module docstring):
    ``allowed`` is the floor ``abs + rel * |b|``, or the baseline's measured
    ``spread["allowed"][name]`` where that is larger (Traj-LLM's metrics)."""
    tolerance = {**DEFAULT_TOLERANCE, **baseline.get("tolerance", {})}
    spread: Mapping[str, float] = (baseline.get("spread") or {}).get("allowed", {})
    expected: Mapping[str, float] = baseline["metrics"]
    out: list[Comparison] = []
    for name in sorted(set(expected) | set(measured)):
        limits = tolerance[metric_kind(name)]
        b = expected.get(name)
        m = measured.get(name)
        allowed = float(limits["abs"]) + float(limits["rel"]) * abs(b if b is not None else 0.0)
        allowed = max(allowed, float(spread.get(name, 0.0)))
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
    """The baseline file, format :data:`BASELINE_FORMAT`; a missing file is a
    :class:`ConfigError` with the ``--update`` command that creates it."""
    if not path.is_file():
        raise ConfigError(
            f"regression baseline {path} not found; create it with "
            f"{UPDATE_COMMAND.format(path=path)}"
        )
    data = read_json(path, "regression baseline")
    if not isinstance(data, dict):
        raise DataError(f"{path}: not a trajbench regression baseline (a JSON object)")
    if data.get("format") != BASELINE_FORMAT or not isinstance(data.get("metrics"), dict):
        raise DataError(
            f"{path}: not a trajbench regression baseline (format {BASELINE_FORMAT} with 'metrics')"
        )
    check_baseline(
        data, path, RegressConfig().to_dict(), regress_training().to_dict(), RegressConfig.from_dict
    )
    return data


def model_identity(config: RegressConfig) -> dict[str, Any]:
    """The Traj-LLM model options in effect beyond the preset's base
    (:func:`trajllm.config.identity_options`: the preset's own and the stored ones)."""
    return identity_options(config.preset, dict(config.training.model_options))


def check_model_identity(config: RegressConfig, baseline: Mapping[str, Any], path: Path) -> None:
    """ConfigError unless the baseline was recorded with the model this code trains:
    its ``model_options_in_effect`` (``{}`` in a file written before the key existed,
    all of which trained the preset's base) equals :func:`model_identity`. A preset that
    turned an option on would otherwise be compared with numbers of another model."""
    recorded = dict(baseline.get("model_options_in_effect") or {})
    current = model_identity(config)
    if recorded != current:
        raise ConfigError(
            f"{path}: recorded with Traj-LLM options {recorded or 'none'} beyond preset "
            f"{config.preset}'s base, but this code trains {current or 'none'} (a preset "
            f"default or --model-option changed); re-record it with "
            f"`{UPDATE_COMMAND.format(path=path)}` and commit it"
        )


def baseline_payload(
    config: RegressConfig, measurement: Measurement, previous: Mapping[str, Any] | None
) -> dict[str, Any]:
    """The JSON written by ``--update``: config, the floor tolerance (kept from the
    previous file), the measured spread (:func:`spread_tolerance` over the config's
    ``spread_seeds``, which ``measurement.per_seed`` must hold), the metrics (Traj-LLM's:
    the mean over ``seeds``), every spread seed's values, and where they came from."""
    tolerance = (
        dict(previous.get("tolerance", DEFAULT_TOLERANCE)) if previous else dict(DEFAULT_TOLERANCE)
    )
    absent = [s for s in config.spread_seeds if s not in measurement.per_seed]
    if absent:
        raise ConfigError(
            f"regression baseline: no measurement for the spread seeds {absent} "
            f"(measure with seeds={list(config.spread_seeds)})"
        )
    mean = seed_mean(measurement.per_seed, list(config.seeds))
    off = [n for n, v in mean.items() if measurement.metrics.get(n) != v]
    if off:
        raise DataError(
            f"regression baseline: {off} are not the mean over the seeds {config.seeds}"
        )
    spread = spread_tolerance(measurement.per_seed, config.spread_seeds, len(config.seeds))
    stuck = unfailable(measurement.metrics, tolerance)
    if stuck:
        raise ConfigError(
            f"regression baseline: {stuck} sit within their tolerance of 1.0 and could never "
            "fail; change the settings or leave them out of the check (trajbench/regress.py)"
        )
    return {
        "format": BASELINE_FORMAT,
        "description": "Metric regression baseline of `trajbench regress`: tiny Traj-LLM "
        "trained with each of config.seeds (its metrics: the mean over them) and the "
        "baselines, on fixed seeded synthetic data. Lower is better for every metric; a "
        "metric regresses when measured > baseline + allowed, allowed = abs + rel * "
        "|baseline| (tolerance, by kind: distance in metres, rate as a fraction), for "
        "Traj-LLM at least spread.allowed = z * sd * sqrt(2 / n), sd the seed-to-seed "
        "standard deviation over spread.seeds (trained at --update), n = len(config.seeds).",
        "config": config.to_dict(),
        "model_options_in_effect": model_identity(config),
        "tolerance": tolerance,
        "spread": spread,
        "data_fingerprint": measurement.data_fingerprint,
        "metrics": dict(sorted(measurement.metrics.items())),
        "per_seed": {
            str(s): dict(sorted(measurement.per_seed[s].items())) for s in config.spread_seeds
        },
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
