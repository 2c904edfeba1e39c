"""Checks of a :class:`~trajbench.harness.experiment.RunConfig` before anything is written: the
options, the device, the shard folder, and that the run's subset fills a batch."""

from __future__ import annotations

import math
from pathlib import Path

import torch

from trajbench import schema
from trajbench.core.errors import ConfigError, DataError
from trajbench.core.io import check_seed
from trajbench.data import nested_subset
from trajbench.harness.experiment.config import VARIANTS, RunConfig
from trajbench.harness.experiment.models import _factory


def validate_config(config: RunConfig) -> None:
    """Raise :class:`ConfigError` / :class:`DataError` for options that cannot work
    (before anything is written)."""
    _factory(config.model)
    config.training.validate()
    if config.variant not in VARIANTS:
        raise ConfigError(f"unknown variant {config.variant!r}; choose one of {VARIANTS}")
    if config.model != "trajllm" and config.variant != "full":
        raise ConfigError(
            f"--variant applies to the trajllm model only (model is {config.model!r})"
        )
    check_seed(config.seed)
    if int(config.k) < 1:
        raise ConfigError(f"k (number of predicted modes) must be >= 1, got {config.k}")
    if not (math.isfinite(float(config.fraction)) and 0.0 < float(config.fraction) <= 1.0):
        raise ConfigError(f"fraction must be in (0, 1], got {config.fraction}")
    if config.top_c is not None and int(config.top_c) < 1:
        raise ConfigError(f"top_c must be >= 1, got {config.top_c}")
    device = _check_device(config.training.device)
    if config.training.precision == "fp16" and device.type != "cuda":
        raise ConfigError(
            f"--precision fp16 needs a CUDA device (device resolves to {device}); "
            "use bf16 or fp32 on the CPU"
        )
    shards = Path(config.shards)
    if not shards.is_dir():
        raise DataError(f"shard folder {shards} does not exist")
    if not (shards / "manifest.json").is_file():
        raise DataError(f"{shards}: no manifest.json; is this a trajbench shard folder?")


def resolve_device(device: str) -> torch.device:
    """``auto`` -> ``cuda`` when torch sees a CUDA device, else ``cpu``; other values
    (cpu, cuda, cuda:N) are checked and returned as a :class:`torch.device`."""
    return _check_device(device)


def _check_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        parsed = torch.device(device)
    except (RuntimeError, ValueError) as error:
        raise ConfigError(f"bad device {device!r}: {error}") from None
    if parsed.type not in ("cpu", "cuda"):
        raise ConfigError(f"device must be auto, cpu or cuda, got {device!r}")
    if parsed.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {device!r} asked for, but torch sees no CUDA device")
    return parsed


def _check_subset_fits(root: Path, split: str, config: RunConfig, batch_size: int) -> None:
    """ConfigError when the run's subset of the train split is smaller than one batch."""
    total = schema.split_row_count(root, split)  # footers checked against the manifest
    used = len(nested_subset(total, float(config.fraction), int(config.seed)))
    if used < batch_size:
        raise ConfigError(
            f"fraction {config.fraction:g} of {split} is {used} samples, fewer than one batch "
            f"({batch_size}); use a larger fraction or a smaller --batch-size"
        )
