"""Evaluating a finished run: rebuild its model from a checkpoint and write its
predictions and metrics (the evaluation loop itself is :mod:`trajbench.eval.evaluation`'s,
shared with the baselines)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from trajbench import schema
from trajbench.core.errors import ConfigError, DataError
from trajbench.data import ShardDataset
from trajbench.eval import evaluation as _evaluation
from trajbench.eval.run_record import RunRecord, is_finished
from trajbench.harness.experiment.checkpoint import load_checkpoint, load_weights
from trajbench.harness.experiment.run_check import (
    check_record_matches_checkpoint,
    checked_run_config,
    rebuild_model,
)
from trajbench.harness.experiment.runtime import _deterministic
from trajbench.harness.experiment.validation import _check_device
from trajbench.report.scenes import checkpoint_suffix


def load_run_model(
    run_dir: Path | str, checkpoint: str = "best"
) -> tuple[nn.Module, dict[str, Any], dict[str, Any]]:
    """Rebuild a run's model from ``checkpoints/<checkpoint>.pt`` (``best`` | ``last``, or a
    path), loaded with ``weights_only=True``. config.json and the checkpoint are checked
    first (:mod:`~trajbench.harness.experiment.run_check`: values by schema, settings
    against the checkpoint's model config, finite weights). Returns (model in eval mode,
    config.json, checkpoint payload)."""
    run_dir = Path(run_dir)
    run_record = RunRecord.read(run_dir)
    config = checked_run_config(run_dir, run_record)
    record = run_record.to_dict()
    path = (
        Path(checkpoint)
        if checkpoint not in ("best", "last")
        else run_dir / "checkpoints" / f"{checkpoint}.pt"
    )
    if not path.is_file():
        raise DataError(f"{run_dir}: no checkpoint {path} (has the run finished an epoch?)")
    payload = load_checkpoint(path)
    check_record_matches_checkpoint(run_dir, run_record, config, payload, path)
    model = rebuild_model(payload, path)
    load_weights(model, payload, path)
    model.eval()
    return model, record, payload


def evaluate(
    run_dir: Path | str,
    split: str = "val",
    shards: Path | str | None = None,
    checkpoint: str = "best",
    device: str = "cpu",
    batch_size: int | None = None,
    threads: int | None = None,
    out_dir: Path | str | None = None,
    per_checkpoint: bool = False,
) -> dict[str, Any]:
    """Predict a split with a trained run and write its predictions and metrics.

    The run's own caps (``max_agents`` / ``max_lanes`` in config.json) are used, and
    shards that do not match the run's (frame, lane segment points, history / future
    steps, schema version) are refused (:func:`trajbench.eval.evaluation.check_shards_match`).
    Writes, atomically: ``predictions_<split>.parquet`` (one row per sample and mode:
    ``sample_id``, ``mode`` (0 = most probable), ``probability``, ``trajectory`` [F*2] in
    the agent frame, ``trajectory_global`` [F*2] = R(-rotation) @ local + origin),
    ``per_sample_<split>.parquet`` (per-sample metrics at k = 1 and K, off-road; see
    :mod:`trajbench.eval.evaluation`) and, last, ``metrics_<split>.json`` (the metrics at
    k = 1 and K, the off-road rate and its ground-truth floor per location when
    ``maps/<location>.drivable.wkb`` exists, the caps, provenance). Returns the JSON.
    ``threads`` defaults to the run's ``threads`` setting. ``out_dir`` (default: the run
    directory) is where the three files go, so that evaluations of another checkpoint do
    not replace the reported one's (sweeps put ``checkpoint="last"`` in ``RUN/eval-last``).
    With ``per_checkpoint`` (``trajbench evaluate``) the names end in the checkpoint's
    :func:`checkpoint_suffix` (``metrics_val_best.json``, ``metrics_val_last.json``), so
    the evaluations of two checkpoints lie side by side.
    """
    run_dir = Path(run_dir)
    parsed_device = _check_device(device)
    model, record, payload = load_run_model(run_dir, checkpoint)
    run = RunRecord.from_dict(record)
    root = Path(shards) if shards is not None else Path(run.setting("shards"))
    if not (root / "manifest.json").is_file():
        raise DataError(f"shard folder {root} has no manifest.json")
    manifest = schema.read_manifest(root)
    available = _evaluation.available_splits(manifest, root)
    if split not in available:
        raise ConfigError(f"{root}: no split {split!r}; the manifest lists {available}")
    max_agents = int(run.setting("max_agents"))
    max_lanes = int(run.setting("max_lanes"))
    dataset = ShardDataset(root, split, max_agents, max_lanes)
    _evaluation.check_shards_match(run_dir, record, root, manifest, dataset)
    seed = int(run.setting("seed"))
    k = int(run.setting("k"))
    model = model.to(parsed_device)
    torch.manual_seed(seed)
    previous_threads = torch.get_num_threads()
    wanted_threads = threads if threads is not None else run.setting("threads", None)
    if wanted_threads is not None:
        torch.set_num_threads(int(wanted_threads))
    try:
        with _deterministic(compiled=False):  # the rebuilt model is eager
            result = _evaluation.evaluate_dataset(
                model,
                dataset,
                k,
                batch_size or run.setting("batch_size", None) or 32,
                parsed_device,
            )
    finally:
        torch.set_num_threads(previous_threads)
    output = _evaluation.run_outputs(
        result,
        root,
        run_dir,
        {
            "model": run.setting("model"),
            "variant": run.setting("variant"),
            "backbone": run.model["backbone"],
            "preset": run.setting("preset"),
            "seed": seed,
            "fraction": run.setting("fraction"),
            "train_commit": run.git_commit,
            "checkpoint": checkpoint,
            "checkpoint_epoch": payload.get("epoch"),
            **({"checkpoint_step": payload["step"]} if "step" in payload else {}),
            "run_finished": is_finished(run_dir),
        },
    )
    target = Path(out_dir) if out_dir is not None else run_dir
    target.mkdir(parents=True, exist_ok=True)
    suffix = checkpoint_suffix(checkpoint) if per_checkpoint else ""
    if suffix:
        output["per_sample_file"] = f"per_sample_{split}{suffix}.parquet"
    _evaluation.write_run_outputs(target, result, output, suffix=suffix)
    return output
