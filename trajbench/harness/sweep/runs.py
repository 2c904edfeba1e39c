"""Running a sweep's runs: the :class:`Runner` that trains and evaluates one (by default
:mod:`trajbench.harness.experiment`), reuse of finished runs (``DONE``) and of fresh
evaluations, parallel jobs, and the metrics the tables take from each evaluation."""

from __future__ import annotations

import functools
import math
import multiprocessing
import numbers
import os
import traceback
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import pyarrow as pa
import pyarrow.parquet as pq
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from trajbench.core.errors import DataError, TrajbenchError
from trajbench.core.io import read_json
from trajbench.core.progress import ProgressLog, is_terminal
from trajbench.eval.metrics import AV2_METRIC_NAMES
from trajbench.eval.run_record import DONE_FILE, RunRecord, is_finished
from trajbench.harness import experiment
from trajbench.harness.sweep.settings import (
    _OFFROAD_KEYS,
    LAST_EVAL_DIR,
    LEARNED_BASELINES,
    METRICS,
    RunResult,
    RunSpec,
    SweepSettings,
    run_name,
)
from trajbench.report import tables


class Runner(Protocol):
    """Trains and evaluates one run; the default wraps :mod:`trajbench.harness.experiment`."""

    def train(self, spec: RunSpec, settings: SweepSettings, run_dir: Path) -> Path: ...

    def evaluate(
        self, run_dir: Path, split: str, checkpoint: str = "best", out_dir: Path | None = None
    ) -> Mapping[str, Any]: ...


class ExperimentRunner:
    """:func:`trajbench.harness.experiment.train` / :func:`~trajbench.harness.experiment.evaluate`."""

    def train(self, spec: RunSpec, settings: SweepSettings, run_dir: Path) -> Path:
        training = settings.training
        if spec.steps is not None:
            training = replace(training, steps=spec.steps)
        if spec.model != "trajllm":  # the Traj-LLM model options are not the baselines'
            training = replace(training, model_options={})
        config = experiment.RunConfig(
            shards=str(settings.shards),
            out=str(run_dir),
            model=spec.model,
            variant=spec.variant,
            k=spec.k,
            fraction=spec.fraction,
            seed=spec.seed,
            training=training,
        )
        # in a log file each run prints its own start, evaluation and end lines; on a
        # terminal the sweep's bar is the only one
        lines = settings.progress and not is_terminal()
        return Path(experiment.train(config, resume=True, progress=lines))

    def evaluate(
        self, run_dir: Path, split: str, checkpoint: str = "best", out_dir: Path | None = None
    ) -> Mapping[str, Any]:
        return experiment.evaluate(run_dir, split=split, checkpoint=checkpoint, out_dir=out_dir)


def pick_metrics(values: Mapping[str, Any], k: int, where: str) -> dict[str, float]:
    """The tables' metrics out of an evaluation dict (top level or ``"metrics"``):
    ``{name}_{k}`` for every name of :data:`METRICS` and k in {1, K}, plus AV2's metrics
    (``av2_*``, written for shards on AV2's grid) and the off-road rate and its
    ground-truth floor when present (top level). Each must be a finite
    number: a NaN read from a metrics file is an error, never a table entry."""

    def number(key: str, value: Any) -> float:
        if (
            isinstance(value, bool)
            or not isinstance(value, numbers.Real)
            or not math.isfinite(value)
        ):
            raise DataError(f"{where}: metric {key!r} must be a finite number, got {value!r}")
        return float(value)

    source: Mapping[str, Any] = values
    if f"minADE_{k}" not in values and isinstance(values.get("metrics"), Mapping):
        source = values["metrics"]
    out: dict[str, float] = {}
    for kk in sorted({1, int(k)}):
        for name in METRICS:
            key = f"{name}_{kk}"
            if key not in source:
                raise DataError(f"{where}: metric {key!r} missing (have {sorted(source)})")
            out[key] = number(key, source[key])
    for kk in sorted({1, int(k)}):
        for name in AV2_METRIC_NAMES:
            if f"{name}_{kk}" in source:
                out[f"{name}_{kk}"] = number(f"{name}_{kk}", source[f"{name}_{kk}"])
    for key in _OFFROAD_KEYS:
        if values.get(key) is not None:
            out[key] = number(key, values[key])
    return out


def _run_result(
    job: _Job, run_dir: Path, metrics: dict[str, float], reused: bool, split: str
) -> RunResult:
    """A RunResult with what the run directory records (per-sample file, convergence,
    selection split: None when the last checkpoint is reported)."""
    last = job.settings.report_checkpoint == "last"
    per_sample = _eval_dir(job, run_dir) / f"per_sample_{split}.parquet"
    details = tables.run_details(run_dir)
    return RunResult(
        job.spec,
        str(run_dir),
        metrics,
        reused,
        _recorded_parameters(run_dir),
        per_sample=str(per_sample) if per_sample.is_file() else None,
        converged=details["converged"],
        selection_split=None if last else details["selection_split"],
        report_split=split,
        checkpoint=job.settings.report_checkpoint,
    )


def _eval_dir(job: _Job, run_dir: Path) -> Path:
    """Where the reported evaluation lives: the run directory for the selected checkpoint,
    ``RUN/eval-last`` for the last one (so neither replaces the other)."""
    return run_dir / LAST_EVAL_DIR if job.settings.report_checkpoint == "last" else run_dir


@dataclass
class _Job:
    spec: RunSpec
    settings: SweepSettings
    run_dir: Path
    runner: Runner
    threads: int


def _recorded_parameters(run_dir: Path) -> int | None:
    """The trainable parameters the run's config.json records (None: not recorded, or
    no readable record)."""
    try:
        return RunRecord.read(run_dir).trainable_parameters
    except DataError:
        return None


def has_scenes(per_sample: Path) -> bool:
    """Whether a per-sample file exists and records each sample's scene (the scene-level
    intervals need it; an older file is evaluated again)."""
    if not per_sample.is_file():
        return False
    try:
        return tables.SCENE_COLUMN in pq.read_schema(per_sample).names
    except (OSError, ValueError, pa.ArrowException):
        return False


def _run_job(job: _Job) -> RunResult:
    """Train (unless ``DONE``) and evaluate one run; runs in a worker process too."""
    torch.set_num_threads(job.threads)
    run_dir = job.run_dir
    reused = is_finished(run_dir)
    if not reused:
        run_dir.parent.mkdir(parents=True, exist_ok=True)
        run_dir = Path(job.runner.train(job.spec, job.settings, run_dir))
        if not is_finished(run_dir):
            raise TrajbenchError(f"{run_dir}: training returned but wrote no {DONE_FILE} file")
    val_split = str(job.settings.val_split)
    eval_dir = _eval_dir(job, run_dir)
    cached = eval_dir / f"metrics_{val_split}.json"
    metrics: dict[str, float] | None = None
    fresh = (
        reused
        and cached.is_file()
        and has_scenes(eval_dir / f"per_sample_{val_split}.parquet")
        and cached.stat().st_mtime >= (run_dir / DONE_FILE).stat().st_mtime
    )
    if fresh:
        try:
            metrics = pick_metrics(read_json(cached, "metrics file"), job.spec.k, str(cached))
        except (ValueError, DataError):
            metrics = None  # an older or partial file: evaluate again
    if metrics is None:
        checkpoint = "last" if job.settings.report_checkpoint == "last" else "best"
        values = job.runner.evaluate(run_dir, val_split, checkpoint=checkpoint, out_dir=eval_dir)
        metrics = pick_metrics(values, job.spec.k, f"{run_dir} ({val_split})")
    return _run_result(job, run_dir, metrics, reused, val_split)


# Cost of one training step relative to the full model's, measured on this project's CPU
# (tiny preset, 1 thread: the LLM variants ~15-25 samples/s, w/o LLM ~2.5x faster, the
# LSTMs ~20x); only the order in which runs are handed to the pool depends on it.
LSTM_STEP_COST = 0.05
NO_LLM_STEP_COST = 0.4


def relative_cost(spec: RunSpec, default_steps: int) -> float:
    """Expected cost of a run, ``steps x relative step cost`` (the full model's step = 1)."""
    if spec.model in LEARNED_BASELINES:
        per_step = LSTM_STEP_COST
    elif spec.variant == "no_llm":
        per_step = NO_LLM_STEP_COST
    else:
        per_step = 1.0
    return per_step * (spec.steps if spec.steps is not None else default_steps)


def execute_runs(
    specs: Sequence[RunSpec],
    settings: SweepSettings,
    runner: Runner | None = None,
    console: Console | None = None,
) -> list[RunResult]:
    """Run every spec (``settings.jobs`` processes at once), reusing finished runs.

    With several processes the runs are handed out longest first (:func:`relative_cost`),
    which shortens the sweep's wall time when run costs differ (the LSTM and w/o LLM are
    much cheaper than the LLM variants); results come back in the order of ``specs``.

    A failed run does not stop the others; after all have ended the failures are
    raised together as one :class:`TrajbenchError` (finished runs stay reusable).
    """
    return execute_groups([(specs, settings)], runner, console)[0]


def execute_groups(
    groups: Sequence[tuple[Sequence[RunSpec], SweepSettings]],
    runner: Runner | None = None,
    console: Console | None = None,
) -> list[list[RunResult]]:
    """:func:`execute_runs` for several groups of specs, each with its own settings (the
    scene folds: one group per fold), in one pool of the first group's ``jobs``
    processes, so the runs of different folds train side by side. Results per group,
    in the order of its specs."""
    runner = runner or ExperimentRunner()
    first = groups[0][1]
    threads = max(1, (os.cpu_count() or 1) // first.jobs)
    jobs = [
        _Job(spec, settings, settings.runs_dir() / run_name(spec, settings), runner, threads)
        for specs, settings in groups
        for spec in specs
    ]
    results: dict[tuple[str, RunSpec], RunResult] = {}
    failures: list[str] = []
    columns = [
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("runs"),
        TimeElapsedColumn(),
    ]
    terminal = is_terminal(console.file if console is not None else None)
    log = ProgressLog("sweep", len(jobs), "runs", enabled=first.progress and not terminal)
    where = sorted({str(job.run_dir.parent) for job in jobs})
    log.line(f"{len(jobs)} runs into {', '.join(where)}, {first.jobs} at a time", done=0)
    with Progress(*columns, console=console, disable=not (first.progress and terminal)) as bar:
        task = bar.add_task("train+evaluate", total=len(jobs))

        def finished(job: _Job, outcome: Callable[[], RunResult]) -> None:
            try:
                result = results[(str(job.run_dir), job.spec)] = outcome()
                status = "reused" if result.reused else "trained"
                metric = f"minADE_{job.spec.k}"
                if metric in result.metrics:
                    status += f", {metric} {result.metrics[metric]:.4f}"
            except TrajbenchError as error:
                failures.append(f"{job.spec.name}: {error}")
                status = "FAILED"
            except Exception as error:  # noqa: BLE001 - reported with its traceback below
                failures.append(
                    f"{job.spec.name}: {type(error).__name__}: {error}\n{traceback.format_exc()}"
                )
                status = "FAILED"
            bar.advance(task)
            log.line(f"end {job.run_dir.name} ({status})", done=len(results) + len(failures))

        if first.jobs == 1 or len(jobs) <= 1:
            for job in jobs:
                bar.update(task, description=job.spec.name)
                log.line(f"start {job.run_dir.name}", done=len(results) + len(failures))
                finished(job, functools.partial(_run_job, job))
        else:
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=first.jobs, mp_context=context) as pool:
                budget = first.steps or 0
                longest_first = sorted(
                    jobs, key=lambda job: -relative_cost(job.spec, budget)
                )  # stable: equal costs keep the order of specs
                futures: list[tuple[_Job, Future[RunResult]]] = [
                    (job, pool.submit(_run_job, job)) for job in longest_first
                ]
                for job, future in futures:
                    finished(job, future.result)
    if failures:
        raise TrajbenchError(
            f"{len(failures)} of {len(jobs)} runs failed (finished runs are kept and "
            "will be reused):\n" + "\n".join(failures)
        )
    return [
        [results[(str(settings.runs_dir() / run_name(spec, settings)), spec)] for spec in specs]
        for specs, settings in groups
    ]
