"""The run directory: the config as run, whether ``--out`` may be used or resumed, and
the records written there (config.json as a :class:`~trajbench.eval.run_record.RunRecord`,
``DONE`` as a :class:`~trajbench.eval.run_record.RunDone`)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import trajbench
from trajbench.core.errors import ConfigError, DataError, TrajbenchError
from trajbench.core.io import LOCK_FILE, output_lock
from trajbench.eval import provenance
from trajbench.eval.run_record import CONFIG_FILE, RunDone, RunRecord, is_finished
from trajbench.harness import options as _training
from trajbench.harness.experiment.config import RunConfig
from trajbench.harness.experiment.models import BuiltModel
from trajbench.harness.experiment.runtime import COMPILE_SETTINGS, _Dist
from trajbench.harness.options import Splits


@dataclass
class _RunState:
    history: list[dict[str, Any]] = field(default_factory=list)
    best_step: int | None = None
    best_value: float = math.inf


def _resolve(config: RunConfig, built: BuiltModel, splits: Splits) -> RunConfig:
    """The config as run: absolute paths, preset values filled in, splits pinned."""
    options = dataclasses.replace(
        config.training.resolved(),
        train_split=splits.train,
        select_split=splits.select if splits.select is not None else _training.NO_SELECTION,
        report_split=splits.report,
    )
    return dataclasses.replace(
        config,
        shards=str(Path(config.shards).resolve()),
        out=str(Path(config.out).resolve()),
        top_c=built.top_c,
        training=options,
    )


# may differ between a run and its resumption (how fast it runs, or its round-off; a
# record from before --compile has no training.compile)
_RESUME_FREE = ("out", "training.device", "training.threads", "training.compile")


@contextlib.contextmanager
def run_dir_lock(out: Path) -> Iterator[None]:
    """Hold the exclusive lock on run directory ``out`` (:func:`trajbench.core.io.output_lock`):
    a second ``train`` into it is refused, naming the holder. Under torchrun rank 0 holds
    it for every rank. A failed run that created ``out`` and wrote nothing removes it."""
    created = not out.exists()
    main_rank = os.environ.get("RANK", "0") == "0"
    try:
        with output_lock(out, "train") if main_rank else contextlib.nullcontext():
            yield
    except BaseException:
        if created and main_rank and out.is_dir():
            if not any(p.name != LOCK_FILE for p in out.iterdir()):
                (out / LOCK_FILE).unlink(missing_ok=True)
                with contextlib.suppress(OSError):
                    out.rmdir()
        raise


def _check_out_dir(out: Path, resume: bool) -> str:
    """``"new"``, ``"resume"`` or ``"done"``; raises for a run that must not be touched."""
    if not out.exists():
        return "new"
    if not out.is_dir():
        raise ConfigError(f"--out {out} exists and is not a directory")
    if is_finished(out):
        if resume:
            return "done"
        try:
            info = RunDone.read(out)
            detail = f" (reported step {info.best_step if info is not None else None})"
        except DataError:
            detail = ""
        raise ConfigError(
            f"{out} holds a finished run{detail}; choose another --out, delete it, "
            f"or pass --resume to leave it as it is"
        )
    if (out / CONFIG_FILE).is_file():
        if resume:
            return "resume"
        last = out / "checkpoints" / "last.pt"
        state = "with checkpoints/last.pt" if last.is_file() else "without a checkpoint yet"
        raise ConfigError(
            f"{out} holds an unfinished run ({state}); pass --resume to continue it or choose another --out"
        )
    # a run killed while writing its first file leaves only hidden temporaries behind
    if any(
        p.name != LOCK_FILE and not (p.name.startswith(".") and p.name.endswith(".tmp"))
        for p in out.iterdir()
    ):
        raise ConfigError(f"--out {out} exists, is not empty and is not a trajbench run directory")
    return "new"


def _run_record(
    resolved: RunConfig,
    built: BuiltModel,
    manifest: Mapping[str, Any],
    counts: Mapping[str, int],
    lane_segment_points: int,
    dist: _Dist,
    per_rank_batch: int,
    steps_per_epoch: int,
    no_decay_names: Sequence[str],
) -> RunRecord:
    """The content of config.json."""
    model = built.module
    options = resolved.training
    source = provenance.data_source(Path(resolved.shards))
    select = None if options.select_split == _training.NO_SELECTION else options.select_split
    return RunRecord(
        run=resolved.to_dict(),
        model={
            "name": resolved.model,
            "config": _json_ready(built.config),
            "backbone": built.backbone,
            "trainable_parameters": int(
                sum(p.numel() for p in model.parameters() if p.requires_grad)
            ),
            "total_parameters": int(sum(p.numel() for p in model.parameters())),
        },
        data={
            "shards": resolved.shards,
            "source": source.label,
            "source_kind": source.kind,
            "manifest": _json_ready(manifest),
            "train_split": options.train_split,
            "selection_split": select,
            "report_split": options.report_split,
            "fraction": resolved.fraction,
            **counts,
            "lane_segment_points": lane_segment_points,
        },
        training={
            "optimizer": "AdamW",
            "steps": options.steps,
            "steps_per_epoch": steps_per_epoch,
            "epochs": (options.steps or 0) / steps_per_epoch,
            "lr_schedule": options.lr_schedule,
            "warmup_steps": options.warmup_steps,
            "eval_every": options.eval_every,
            "precision": options.precision,
            "compile": _json_ready(COMPILE_SETTINGS) if options.compile else None,
            "world_size": dist.world,
            "per_rank_batch_size": per_rank_batch,
            "global_batch_size": per_rank_batch * dist.world,
            "no_decay_parameters": list(no_decay_names),
            "selection": _selection_text(resolved.k, select),
            "selection_split": select,
            "report_split": options.report_split,
        },
        git_commit=provenance.git_commit(),
        trajbench_version=_trajbench_version(),
    )


def _selection_text(k: int, select: str | None) -> str:
    return f"lowest minADE_{k} on {select}" if select is not None else "none (last checkpoint)"


def _write_done(
    out: Path,
    state: _RunState,
    resolved: RunConfig,
    splits: Splits,
    total_steps: int,
    stopped_early: bool,
    last_path: Path,
) -> None:
    """``DONE``: the reported checkpoint and its metrics, ``converged``, the splits."""
    selection_key = f"minADE_{resolved.k}"
    history = state.history
    if splits.select is not None:
        if state.best_step is None:
            raise TrajbenchError(
                f"{out}: {splits.select} {selection_key} was never finite; no best step"
            )
        best = next(r for r in history if r["step"] == state.best_step)
        curve = [float(r["select"][selection_key]) for r in history]
        metric = f"{selection_key} on {splits.select}"
    else:
        best = history[-1]
        curve = [float(r["train"]["total"]) for r in history]
        metric = "training loss (mean per evaluation interval)"
    steps = [int(r["step"]) for r in history]
    horizon = steps[-1] if stopped_early else total_steps
    short = _training.too_short_to_tell(steps, horizon)
    RunDone(
        best_step=int(best["step"]),
        best_metrics=best["select"],
        reported_checkpoint="best" if splits.select is not None else "last",
        selection=_selection_text(resolved.k, splits.select),
        selection_split=splits.select,
        report_split=splits.report,
        converged=None if short else _training.converged(steps, curve, horizon),
        convergence={
            "too_short": short,  # too few evaluations for the rule: converged is null
            "metric": metric,
            "rule": "(best at step <= 0.8 S - best overall) / best at step <= 0.8 S < 0.02",
            "horizon_steps": horizon,
        },
        steps=total_steps,
        early_stopped=stopped_early,
        final_step=steps[-1],
        final_metrics=history[-1]["select"],
        final_train=history[-1]["train"],
        finished=provenance.utc_now(),
    ).write(out)


def _flatten(values: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, Mapping):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _check_resumable(out: Path, record: RunRecord, finished: bool = False) -> None:
    """Refuse to resume ``out`` with settings other than its own (``_RESUME_FREE`` aside),
    naming each difference. A ``finished`` run is never extended (a longer run has
    another learning-rate schedule): more ``--steps`` is refused like any other change."""
    stored_record = RunRecord.read(out)
    stored = _flatten(stored_record.run)
    differences = []
    for key, value in _flatten(record.run).items():
        if key not in _RESUME_FREE and stored.get(key) != value:
            differences.append(f"{key}: run has {stored.get(key)!r}, now {value!r}")
    if stored_record.model.get("config") != record.model["config"]:
        differences.append("model config differs (preset or model code changed)")
    if differences and finished:
        raise ConfigError(
            f"{out} holds a finished run with other settings ({'; '.join(differences)}); "
            "a finished run is not extended or retrained: use a new --out"
        )
    if differences:
        raise ConfigError(
            f"cannot resume {out}: the configuration differs ({'; '.join(differences)})"
        )


def _trajbench_version() -> str:
    return str(trajbench.__version__)


def _json_ready(value: Any) -> Any:
    """Plain JSON values (tuples -> lists, numpy scalars -> python)."""
    return json.loads(
        json.dumps(value, default=lambda v: v.item() if hasattr(v, "item") else str(v))
    )
