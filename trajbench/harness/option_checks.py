"""The checks of :class:`~trajbench.harness.options.TrainingOptions`: every field's type,
range and name, the same whether the options come from the command line or from a run's
``config.json`` (only how a field is named in the message differs).

No torch here (``trajbench --help`` stays torch-free).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from trajbench.core.errors import ConfigError
from trajllm.presets import PRESET_NAMES, get_preset

if TYPE_CHECKING:
    from trajbench.harness.options import TrainingOptions

LR_SCHEDULES = ("warmup_cosine", "cosine", "constant")
PRECISIONS = ("fp32", "bf16", "fp16")


def option_flag(field_name: str) -> str:
    """The command-line flag of a training option: ``max_agents`` -> ``--max-agents``."""
    return "--" + field_name.replace("_", "-")


def check_training_options(options: TrainingOptions, name: Callable[[str], str]) -> None:
    """Raise a one-line :class:`ConfigError` for a value that cannot work.

    Known names (preset, lr schedule, precision, device text); integers >= 1 (steps,
    batch size, evaluation interval, patience, threads, caps; None where optional);
    finite numbers (lr > 0, weight decay >= 0, grad clip >= 0); booleans (compile, decay
    exclusions); an integer warmup in 0..steps-1; non-empty text or None (backbone, its
    path, the split names); an object of model options. Booleans are not integers.
    """
    if not isinstance(options.preset, str) or options.preset not in PRESET_NAMES:
        raise ConfigError(
            f"unknown preset {options.preset!r} ({name('preset')}); choose one of {PRESET_NAMES}"
        )
    for key in ("steps", "batch_size", "eval_every", "early_stopping_patience", "threads"):
        positive_int(name(key), getattr(options, key))
    positive_int(name("max_agents"), options.max_agents, optional=False)
    positive_int(name("max_lanes"), options.max_lanes, optional=False)
    if options.lr is not None and not (finite(options.lr) and options.lr > 0.0):
        raise ConfigError(f"{name('lr')} must be a finite number > 0, got {options.lr!r}")
    for key, number in (("weight_decay", options.weight_decay), ("grad_clip", options.grad_clip)):
        if number is None and key == "weight_decay":  # None: the preset's
            continue
        if number is None or not (finite(number) and number >= 0.0):
            raise ConfigError(f"{name(key)} must be a finite number >= 0, got {number!r}")
    for key, text, known in (
        ("lr_schedule", options.lr_schedule, LR_SCHEDULES),
        ("precision", options.precision, PRECISIONS),
    ):
        if not isinstance(text, str) or text not in known:
            raise ConfigError(f"unknown {name(key)} {text!r}; choose one of {known}")
    for key in ("compile", "decay_exclusions"):
        if not isinstance(getattr(options, key), bool):
            raise ConfigError(f"{name(key)} must be true or false, got {getattr(options, key)!r}")
    _check_warmup(options, name)
    if not isinstance(options.device, str):
        raise ConfigError(f"{name('device')} must be text, got {options.device!r}")
    check_device_text(options.device, name("device"))
    for key in ("backbone", "backbone_path", "train_split", "select_split", "report_split"):
        value = getattr(options, key)
        if value is not None and not (isinstance(value, str) and value.strip()):
            raise ConfigError(f"{name(key)} must be a non-empty text, got {value!r}")
    if not isinstance(options.model_options, Mapping):
        raise ConfigError(
            f"{name('model_options')} must be an object, got {options.model_options!r}"
        )


def _check_warmup(options: TrainingOptions, name: Callable[[str], str]) -> None:
    warmup = options.warmup_steps
    if warmup is None:
        return
    if isinstance(warmup, bool) or not isinstance(warmup, int):
        raise ConfigError(f"{name('warmup_steps')} must be an integer, got {warmup!r}")
    if warmup < 0:
        raise ConfigError(f"{name('warmup_steps')} must be >= 0, got {warmup}")
    steps = (
        options.steps if options.steps is not None else get_preset(options.preset).training.steps
    )
    if warmup >= steps:
        raise ConfigError(
            f"{name('warmup_steps')} ({warmup}) must be smaller than {name('steps')} ({steps})"
        )


def finite(value: Any) -> bool:
    """A real number (int or float, not a boolean) that is finite."""
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


def positive_int(flag: str, value: Any, optional: bool = True) -> None:
    """ConfigError unless ``value`` is an integer >= 1 (or None when ``optional``)."""
    if value is None and optional:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{flag} must be an integer >= 1, got {value!r}")


def check_device_text(device: str, flag: str = "--device") -> None:
    """``auto``, ``cpu``, ``cuda`` or ``cuda:N`` (N >= 0); ConfigError otherwise."""
    if not re.fullmatch(r"auto|cpu|cuda(:\d+)?", str(device)):
        raise ConfigError(f"{flag} must be auto, cpu, cuda or cuda:N, got {device!r}")
