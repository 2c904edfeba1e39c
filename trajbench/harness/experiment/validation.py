"""Checks of a :class:`~trajbench.harness.experiment.RunConfig` before anything is written: the
options, the device, the shard folder, and that the run's subset fills a batch."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch

from trajbench import schema
from trajbench.core.errors import ConfigError, DataError
from trajbench.core.io import check_seed
from trajbench.data import nested_subset
from trajbench.harness.experiment.config import VARIANTS, RunConfig
from trajbench.harness.experiment.models import _factory
from trajbench.harness.option_checks import finite, option_flag, positive_int
from trajbench.harness.options import TrainingOptions


def validate_config(config: RunConfig) -> None:
    """Raise :class:`ConfigError` / :class:`DataError` for options that cannot work
    (before anything is written): :func:`check_run_values`, then the device and the
    shard folder."""
    check_run_values(config)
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


def check_run_values(config: RunConfig, name: Callable[[str], str] | None = None) -> None:
    """The values of a run config, by type and range, with no look at the machine or
    the data: the model and variant names, the training options
    (:meth:`~trajbench.harness.options.TrainingOptions.validate`), a seed in
    0..2**32-1, integers ``k`` >= 1 and ``top_c`` >= 1 (or None), a real ``fraction``
    in (0, 1]. ``name(field)`` is how a field is called in the message (default its
    flag; for ``training`` fields ``name("training.<field>")`` is asked)."""
    given = name

    def training_name(key: str) -> str:
        return option_flag(key) if given is None else given(f"training.{key}")

    name = given or option_flag
    if not isinstance(config.model, str):
        raise ConfigError(f"{name('model')} must be a model name, got {config.model!r}")
    try:
        _factory(config.model)
    except ConfigError as error:
        raise ConfigError(f"{name('model')}: {error}") from None
    if not isinstance(config.training, TrainingOptions):
        raise ConfigError(f"{name('training')} must be an object of training options")
    config.training.validate(training_name)
    if not isinstance(config.variant, str) or config.variant not in VARIANTS:
        raise ConfigError(
            f"unknown variant {config.variant!r} ({name('variant')}); choose one of {VARIANTS}"
        )
    if config.model != "trajllm" and config.variant != "full":
        raise ConfigError(
            f"{name('variant')} applies to the trajllm model only (model is {config.model!r})"
        )
    check_seed(config.seed, name("seed"))
    positive_int(name("k"), config.k, optional=False)
    positive_int(name("top_c"), config.top_c)
    if not (finite(config.fraction) and 0.0 < float(config.fraction) <= 1.0):
        raise ConfigError(f"{name('fraction')} must be a number in (0, 1], got {config.fraction!r}")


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
