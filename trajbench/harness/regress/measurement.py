"""One measurement of the regression check (:func:`measure`): the synthetic data made
and converted once, Traj-LLM trained and evaluated once per seed, the baselines evaluated
once; the checked metrics in a :class:`Measurement`."""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from trajbench.baselines import get_baseline
from trajbench.core.errors import ConfigError, DataError
from trajbench.core.io import output_lock
from trajbench.eval.run_record import RunRecord
from trajbench.harness import experiment
from trajbench.harness.regress.config import RegressConfig, checked_metrics
from trajbench.harness.regress.spread import seed_mean
from trajbench.harness.sweep import evaluate_predictor, synthetic_shards
from trajbench.schema.manifest import Manifest


@dataclass
class Measurement:
    """The checked metrics (Traj-LLM's: the mean over the config's ``seeds``), and every
    trained seed's Traj-LLM values in ``per_seed`` (seed -> name -> value)."""

    metrics: dict[str, float]
    data_fingerprint: str
    seconds: float
    details: dict[str, Any] = field(default_factory=dict)
    per_seed: dict[int, dict[str, float]] = field(default_factory=dict)


def make_data(config: RegressConfig, folder: Path, reuse: bool = False) -> Path:
    """Synthesize the dataroot and convert the two splits; returns the shard folder
    (:func:`trajbench.harness.sweep.synthetic_shards`; ``reuse``: keep what a run with
    the same data settings left in ``folder``)."""
    from trajbench.converters.synthetic import SynthConfig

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
