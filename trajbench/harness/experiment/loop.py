"""The training loop: :func:`train` runs a :class:`~trajbench.harness.experiment.RunConfig` for
its step budget, evaluating on the selection split, checkpointing and recording as it
goes (see :mod:`trajbench.harness.experiment` for the run directory and the reproducibility
rules)."""

from __future__ import annotations

import contextlib
import math
import os
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console
from torch import nn

from trajbench import schema
from trajbench.core.errors import ConfigError, TrajbenchError
from trajbench.data import ShardDataset, nested_subset
from trajbench.eval import evaluation as _evaluation
from trajbench.eval.metrics import METRIC_NAMES, compute_per_sample_metrics
from trajbench.eval.run_record import write_metrics
from trajbench.harness import options as _training
from trajbench.harness.experiment.checkpoint import (
    CHECKPOINT_FORMAT,
    _atomic_torch_save,
    _rng_state,
    _set_rng_state,
    checkpoint_weights,
    frozen_parameter_names,
    load_checkpoint,
    load_weights,
    weights_digest,
)
from trajbench.harness.experiment.config import RunConfig
from trajbench.harness.experiment.models import _factory
from trajbench.harness.experiment.progress import TrainProgress
from trajbench.harness.experiment.rundir import (
    _check_out_dir,
    _check_resumable,
    _json_ready,
    _resolve,
    _run_record,
    _RunState,
    _selection_text,
    _write_done,
    run_dir_lock,
)
from trajbench.harness.experiment.runtime import (
    _deterministic,
    _Dist,
    _dist_from_env,
    _env_info,
    _LossModule,
    _seed_epoch,
    compile_errors,
    compile_model,
    epoch_indices,
)
from trajbench.harness.experiment.selection_record import SelectionRecord
from trajbench.harness.experiment.validation import (
    _check_device,
    _check_subset_fits,
    validate_config,
)
from trajbench.harness.options import Splits, TrainingOptions, resolve_splits

# the evaluation loop's prediction pass and targets (trajbench.eval.evaluation)
predict_dataset = _evaluation.predict_dataset
_targets = _evaluation.targets


def _validate(
    model: nn.Module, dataset: ShardDataset, k: int, batch_size: int, device: torch.device
) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """The selection split's per-sample metrics at k in {1, K}, and their means at k = K
    (the means :func:`trajbench.eval.metrics.compute_metrics` gives, from the same pass)."""
    traj, prob = predict_dataset(model, dataset, k, batch_size, device)
    future, mask = _targets(dataset)
    per_sample = compute_per_sample_metrics(traj, prob, future, mask, ks=sorted({1, k}))
    means = {f"{name}_{k}": float(per_sample[f"{name}_{k}"].mean()) for name in METRIC_NAMES}
    return means, per_sample


def train(
    config: RunConfig,
    resume: bool = False,
    progress: bool = True,
    stop_after_step: int | None = None,
    on_eval: Callable[[int, nn.Module], None] | None = None,
) -> Path:
    """Train ``config`` for its step budget into its run directory; return the directory.

    Per optimizer step s (0-based, of S = ``steps``): the lr of
    :func:`trajbench.harness.options.lr_at`, AdamW on ``loss(batch)["total"]`` (under
    ``torch.autocast`` for bf16 / fp16, with a gradient scaler for fp16), weight decay
    except on :func:`trajbench.harness.options.no_decay` parameters, gradient-norm clipping at
    ``grad_clip``. Epochs are derived: ``ceil(n / batch)`` steps each, each with its own
    seeded order (:func:`epoch_indices`, :func:`_seed_epoch`); the last one is cut at S.

    Every ``eval_every`` steps and after step S: ``minADE_k`` etc. on the selection
    split (:func:`_validate`), one row of metrics.csv/json, ``checkpoints/best.pt`` when
    the selection ``minADE_k`` is the lowest so far (first on ties), then
    ``checkpoints/last.pt`` (written after metrics.json, so that a kill between the two
    never leaves metrics.json behind last.pt). Without a selection split ``best.pt`` is
    the final model (the reported checkpoint is the last one). With
    ``early_stopping_patience`` P, training stops at the first evaluation P or more
    steps after the best one. ``DONE`` is written last: reported step and metrics,
    ``converged`` (:func:`trajbench.harness.options.converged`), splits.

    With ``compile`` (``--compile``) the model's forward runs through ``torch.compile``
    (:func:`~trajbench.harness.experiment.runtime.compile_model`), in the training steps and the
    selection evaluations; a compiler failure is a ConfigError, never an eager fall-back.

    ``stop_after_step`` ends the call after the evaluation at that step, without ``DONE``,
    as a kill would (used to test ``resume``). ``on_eval(step, model)`` is called on every
    rank after each evaluation's files are written (``model`` unwrapped from DDP). With
    ``resume``, training continues from ``last.pt`` of the same configuration and ends
    bit-identical to an uninterrupted run (same device and thread count).
    """
    validate_config(config)
    options = config.training.resolved()
    splits = resolve_splits(config.shards, options)
    if options.early_stopping_patience is not None and splits.select is None:
        raise ConfigError(
            "--early-stopping-patience needs a selection split (--select-split); "
            f"{config.shards} has none"
        )
    _check_subset_fits(Path(config.shards), splits.train, config, int(options.batch_size or 1))
    out = Path(config.out)
    with run_dir_lock(out):
        mode = _check_out_dir(out, resume)
        device = _check_device(options.device)
        if device.type == "cuda":  # deterministic cuBLAS; must be set before its first use
            os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        dist = _dist_from_env(str(device))
        if dist.active and device.type == "cuda":
            device = torch.device("cuda", dist.local_rank)
            torch.cuda.set_device(device)
        threads = torch.get_num_threads()
        if options.threads is not None:
            torch.set_num_threads(options.threads)
        try:
            with _deterministic():
                _train(config, splits, out, mode, device, dist, progress, stop_after_step, on_eval)
        finally:
            torch.set_num_threads(threads)
            if dist.owns_group:
                torch.distributed.destroy_process_group()
        return out


@dataclass
class _Training:
    """What the step loop needs (built once per run)."""

    resolved: RunConfig
    train_set: ShardDataset
    network: nn.Module  # the loss module, DDP-wrapped under torchrun
    optimizer: torch.optim.Optimizer
    trainable: list[nn.Parameter]
    scaler: Any  # torch.amp.GradScaler for fp16, else None
    per_rank_batch: int
    steps_per_epoch: int
    device: torch.device
    dist: _Dist

    def autocast(self) -> Any:
        precision = self.resolved.training.precision
        if precision == "fp32":
            return contextlib.nullcontext()
        dtype = torch.bfloat16 if precision == "bf16" else torch.float16
        return torch.autocast(device_type=self.device.type, dtype=dtype)


def _train_step(t: _Training, step: int, order: Sequence[int], sums: dict[str, float]) -> int:
    """Optimizer step ``step`` (0-based) on this rank's slice of the epoch's ``order``;
    adds each loss term times the batch size to ``sums``; returns the samples seen."""
    options = t.resolved.training
    within = step % t.steps_per_epoch
    chunk = [
        t.train_set.samples[i]
        for i in order[within * t.per_rank_batch : (within + 1) * t.per_rank_batch]
    ]
    lr = _training.lr_at(
        step, float(options.lr or 0.0), int(options.steps or 1), int(options.warmup_steps or 0),
        options.lr_schedule,
    )  # fmt: skip
    for group in t.optimizer.param_groups:
        group["lr"] = lr
    batch = t.train_set.collate(chunk).to(t.device)
    with t.autocast():
        losses = t.network(batch)
    if "total" not in losses:
        raise TrajbenchError(
            f"model {t.resolved.model!r}: loss() returned no 'total' ({sorted(losses)})"
        )
    if not bool(torch.isfinite(losses["total"])):
        raise TrajbenchError(
            f"non-finite training loss {float(losses['total'])} at step {step + 1} "
            f"(samples {batch.sample_id[:4]}...); try a lower --lr or --grad-clip"
        )
    t.optimizer.zero_grad(set_to_none=True)
    total = losses["total"].float()
    if t.scaler is not None:
        t.scaler.scale(total).backward()
        t.scaler.unscale_(t.optimizer)
    else:
        total.backward()
    if options.grad_clip > 0.0:
        torch.nn.utils.clip_grad_norm_(t.trainable, options.grad_clip)
    if t.scaler is not None:
        t.scaler.step(t.optimizer)
        t.scaler.update()
    else:
        t.optimizer.step()
    for name, value in losses.items():
        sums[name] = sums.get(name, 0.0) + float(value.detach().float()) * len(chunk)
    return len(chunk)


def _train(
    config: RunConfig,
    splits: Splits,
    out: Path,
    mode: str,
    device: torch.device,
    dist: _Dist,
    progress: bool,
    stop_after_step: int | None,
    on_eval: Callable[[int, nn.Module], None] | None,
) -> None:
    torch.manual_seed(config.seed)
    np.random.seed(config.seed)
    random.seed(config.seed)
    built = _factory(config.model).build(config)
    resolved = _resolve(config, built, splits)
    options = resolved.training
    total_steps, eval_every = int(options.steps or 0), int(options.eval_every or 1)
    assert options.batch_size is not None and options.lr is not None

    root = Path(resolved.shards)
    manifest = schema.read_manifest(root)
    full_train = ShardDataset(root, splits.train, options.max_agents, options.max_lanes)
    used = nested_subset(len(full_train), resolved.fraction, resolved.seed)
    train_set = ShardDataset(
        root, splits.train, options.max_agents, options.max_lanes, indices=used
    )
    if len(train_set) < options.batch_size:
        raise ConfigError(
            f"{len(train_set)} training samples, fewer than one batch ({options.batch_size})"
        )
    select_set = (
        ShardDataset(root, splits.select, options.max_agents, options.max_lanes)
        if splits.select is not None
        else None
    )
    per_rank_batch = math.ceil(options.batch_size / dist.world)
    steps_per_epoch = math.ceil(math.ceil(len(train_set) / dist.world) / per_rank_batch)

    model = built.module.to(device)
    if options.compile:  # in place: the state-dict keys (and checkpoints) stay the eager ones
        compile_model(model, device)
    frozen = frozen_parameter_names(model)
    frozen_digest = weights_digest(model, frozen)
    named = _training.named_trainable(model)
    if not named:
        raise ConfigError(f"model {config.model!r} has no trainable parameters")
    groups, no_decay_names = _training.parameter_groups(
        named, float(options.weight_decay or 0.0), options.decay_exclusions
    )
    # foreach: one multi-tensor update per group instead of a Python loop over the ~110
    # parameter tensors (on CPU 17 -> 7 ms per tiny step, bit-identical parameters)
    optimizer = torch.optim.AdamW(groups, lr=options.lr, foreach=True)
    scaler = torch.amp.GradScaler("cuda") if options.precision == "fp16" else None
    counts = {
        "train_samples_total": len(full_train),
        "train_samples_used": len(train_set),
        "selection_samples": len(select_set) if select_set is not None else 0,
    }
    record = _run_record(
        resolved, built, manifest, counts, full_train.lane_segment_points, dist,
        per_rank_batch, steps_per_epoch, no_decay_names,
    )  # fmt: skip

    state = _RunState()
    start_step = 0
    last_path = out / "checkpoints" / "last.pt"
    if mode == "done":  # --resume of a finished run: only with its own settings
        _check_resumable(out, record, finished=True)
        if progress:
            Console(stderr=True).print(
                f"{out}: the run is already finished with these settings; nothing to do",
                markup=False,
            )
        return
    if mode == "resume":
        _check_resumable(out, record)
        if last_path.is_file():
            payload = load_checkpoint(last_path)
            load_weights(model, payload, last_path)
            optimizer.load_state_dict(payload["optimizer"])
            if scaler is not None and payload.get("scaler") is not None:
                scaler.load_state_dict(payload["scaler"])
            start_step = int(payload["step"])
            best_step = payload.get("best_step")
            state = _RunState(
                list(payload["history"]),
                None if best_step is None else int(best_step),
                float(payload["best_value"]),
            )
            _set_rng_state(payload["rng"])
    dist.barrier()  # every rank has inspected the directory before rank 0 writes to it
    selection_record = (
        SelectionRecord.resume(out, [str(s["sample_id"]) for s in select_set.samples], start_step)
        if select_set is not None and dist.main
        else None
    )
    selection_key = f"minADE_{resolved.k}"
    summary = {
        "steps": total_steps,
        "selection": _selection_text(resolved.k, splits.select),
        "selection_split": splits.select,
        "report_split": splits.report,
    }
    if dist.main:
        out.mkdir(parents=True, exist_ok=True)
        if mode == "new":
            record.write(out)
        schema.atomic_write_json(out / "env.json", _env_info(device, dist.world))
        if state.history:  # metrics.json as of last.pt (a kill may have left it behind)
            write_metrics(out, state.history, {**summary, "best_step": state.best_step})

    network: nn.Module = _LossModule(model)
    if dist.active:
        # unused parameters can be data dependent (e.g. a batch without lanes)
        network = nn.parallel.DistributedDataParallel(
            network,
            device_ids=[device.index] if device.type == "cuda" else None,
            find_unused_parameters=True,
        )
    trainable = [p for _, p, _ in named]
    t = _Training(
        resolved, train_set, network, optimizer, trainable, scaler, per_rank_batch,
        steps_per_epoch, device, dist,
    )  # fmt: skip
    common = {
        "format": CHECKPOINT_FORMAT,
        "model_name": resolved.model,
        "model_config": _json_ready(built.config),
        "frozen": frozen,
        "frozen_digest": frozen_digest,
    }
    step = start_step
    stopped_early = bool(state.history) and _patience_spent(state, options, step)
    sums: dict[str, float] = {}
    seen = 0
    started = time.perf_counter()
    order: list[int] = []
    order_epoch = -1
    with TrainProgress(progress and dist.main, out, total_steps, step, dist.main) as shown:
        shown.started(
            f"{resolved.model}, {resolved.variant}, K={resolved.k}, seed {resolved.seed}, "
            f"{len(train_set)} training samples"
        )
        network.train()
        while step < total_steps and not stopped_early:
            epoch, within = divmod(step, steps_per_epoch)
            if within == 0:
                _seed_epoch(resolved.seed, epoch)
            if order_epoch != epoch:
                order = epoch_indices(len(train_set), resolved.seed, epoch, dist.rank, dist.world)
                order_epoch = epoch
            with compile_errors(options.compile, f"training step {step + 1}"):
                seen += _train_step(t, step, order, sums)
            lr = float(optimizer.param_groups[0]["lr"])
            step += 1
            elapsed = max(time.perf_counter() - started, 1e-9)
            shown.advanced(sums["total"] / max(seen, 1), seen * dist.world / elapsed)
            if step % eval_every and step != total_steps:
                continue
            train_means = _reduce_means(sums, seen, dist, device)
            if dist.main:
                values: dict[str, float] | None = None
                if select_set is not None and selection_record is not None:
                    with compile_errors(options.compile, f"the evaluation at step {step}"):
                        values, per_sample = _validate(
                            model, select_set, resolved.k, per_rank_batch, device
                        )
                    selection_record.append(step, per_sample)
                    selection_record.write(out)
                state.history.append(
                    {
                        "step": step,
                        "epoch": round(step / steps_per_epoch, 6),
                        "lr": lr,
                        "seconds": elapsed,
                        "train_samples_per_second": seen * dist.world / elapsed,
                        "train": train_means,
                        "select": values,
                    }
                )
                improved = values is not None and (
                    math.isfinite(values[selection_key])
                    and values[selection_key] < state.best_value
                )
                if improved:
                    assert values is not None
                    state.best_value, state.best_step = values[selection_key], step
                weights = {
                    **common,
                    "model": checkpoint_weights(model, frozen),
                    "step": step,
                    "epoch": math.ceil(step / steps_per_epoch),
                    "metrics": values,
                }
                final = step == total_steps
                if improved or (select_set is None and final):
                    _atomic_torch_save({**weights, "kind": "best"}, out / "checkpoints" / "best.pt")
                write_metrics(out, state.history, {**summary, "best_step": state.best_step})
                shown.recorded(state.history[-1])
                _atomic_torch_save(
                    {
                        **weights,
                        "kind": "last",
                        "optimizer": optimizer.state_dict(),
                        "scaler": scaler.state_dict() if scaler is not None else None,
                        "rng": _rng_state(),
                        "history": state.history,
                        "best_step": state.best_step,
                        "best_value": state.best_value,
                    },
                    last_path,
                )
                selected = (
                    f"{splits.select} {selection_key} {values[selection_key]:.4f}"
                    if values is not None
                    else "no selection split"
                )
                shown.evaluated(
                    step,
                    f"train loss {train_means['total']:.4f}, {selected}"
                    + (" (best)" if improved else ""),
                )
            stopped_early = _patience_spent(state, options, step)
            if dist.active:  # only rank 0 tracks the best step: it decides for every rank
                flag = torch.tensor([int(stopped_early)], device=device)
                torch.distributed.broadcast(flag, src=0)
                stopped_early = bool(flag.item())
            dist.barrier()
            if on_eval is not None:
                on_eval(step, model)
            sums, seen, started = {}, 0, time.perf_counter()
            if stop_after_step is not None and stop_after_step <= step < total_steps:
                return
    if dist.main:
        _write_done(out, state, resolved, splits, total_steps, stopped_early, last_path)
        ended = "stopped early" if stopped_early else "done"
        shown.ended(step, f"{ended}, reported step {state.best_step or step}")
    dist.barrier()


def _patience_spent(state: _RunState, options: TrainingOptions, step: int) -> bool:
    patience = options.early_stopping_patience
    return (
        patience is not None
        and state.best_step is not None
        and step - state.best_step >= patience
        and step < int(options.steps or 0)
    )


def _reduce_means(
    sums: dict[str, float], seen: int, dist: _Dist, device: torch.device
) -> dict[str, float]:
    """Sample-weighted mean of each loss since the last evaluation (over all ranks under DDP)."""
    names = sorted(sums)
    if dist.active:
        values = torch.tensor(
            [sums[n] for n in names] + [float(seen)], dtype=torch.float64, device=device
        )
        torch.distributed.all_reduce(values)
        totals = values.cpu().tolist()
        return {n: totals[i] / totals[-1] for i, n in enumerate(names)}
    return {n: sums[n] / max(seen, 1) for n in names}
