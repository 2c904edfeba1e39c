"""``--model-option KEY=VALUE``: Traj-LLM model-config fields set from the command line.

A model option sets one field of :class:`trajllm.config.TrajLLMConfig` over the preset
and the variant (``replace(preset(P, variant=V, num_modes=K, ...), **options)``, done by
:mod:`trajbench.harness.experiment.models`), so ``--model-option mode_target=soft`` holds for
every variant of an ablation. The options live in
:attr:`trajbench.harness.options.TrainingOptions.model_options` as typed values
(``{"mode_target": "soft", "latent_dim": 8}``) and are part of a Traj-LLM run's identity
(:func:`identity_suffix` of :func:`trajllm.config.identity_options`, which also counts
the options a preset turns on itself); the baselines (constant velocity, lane following, the LSTM,
which has its own config) never see them.

VALUE is parsed by the field's declared type:

- ``bool``: ``true`` / ``false`` / ``1`` / ``0`` (any case);
- ``int``: an optional sign and digits (``8``, ``-1``);
- ``float``: any finite number (``0.5``, ``1e-3``); an int value is stored as a float;
- ``str``: the text as given;
- ``X | None``: ``none`` (any case) is None, anything else is parsed as ``X``.

Refused (:data:`REFUSED`): the fields a run sets through its own flags (variant, K,
seed, backbone), the training hyper-parameters the trainer takes from the training
options (lr, weight decay, batch size, epochs), and the sizes fixed by the data.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any

from trajbench.core.errors import ConfigError
from trajllm.config import TrajLLMConfig
from trajllm.presets import identity_options, preset

FLAG = "--model-option"
# field -> where it is set instead of --model-option
REFUSED: dict[str, str] = {
    "variant": "set by --variant (train, fewshot) or --variants (ablate)",
    "num_modes": "set by --k",
    "seed": "set by --seed (train) or --seeds (ablate, fewshot)",
    "backbone": "set by --backbone",
    "backbone_path": "set by --backbone-path",
    "history_steps": "fixed by the data (the shard schema's history length)",
    "future_steps": "fixed by the data (the shard schema's future length)",
    "num_agent_types": "fixed by the data (the shard schema's agent type codes)",
}
_TRUE = ("true", "1")
_FALSE = ("false", "0")
_INT = re.compile(r"[+-]?\d+")


def field_types() -> dict[str, Any]:
    """Every :class:`TrajLLMConfig` field with its declared type (``int``, ``float | None``...)."""
    hints = typing.get_type_hints(TrajLLMConfig)
    return {f.name: hints[f.name] for f in dataclasses.fields(TrajLLMConfig)}


def overridable() -> dict[str, Any]:
    """The fields ``--model-option`` may set (all but :data:`REFUSED`), with their types."""
    return {name: kind for name, kind in field_types().items() if name not in REFUSED}


def _split_optional(kind: Any) -> tuple[Any, bool]:
    """``(X, True)`` for ``X | None``, ``(kind, False)`` otherwise."""
    if isinstance(kind, types.UnionType) or typing.get_origin(kind) is typing.Union:
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(kind)) == 2:
            return args[0], True
    return kind, False


def type_text(kind: Any) -> str:
    """What a VALUE of this type looks like, for the error messages."""
    base, optional = _split_optional(kind)
    text = {
        bool: "a boolean (true/false/1/0)",
        int: "an integer",
        float: "a finite number",
        str: "a string",
    }.get(base, str(base))
    return f"{text} or none" if optional else text


def _key_check(key: str, where: str) -> Any:
    """The declared type of ``key``; ConfigError for an unknown or refused key."""
    types_ = field_types()
    if key in REFUSED:
        raise ConfigError(f"{where}: {key!r} cannot be a model option: it is {REFUSED[key]}")
    if key not in types_:
        raise ConfigError(
            f"{where}: {key!r} is not a Traj-LLM config field; valid keys: "
            f"{', '.join(sorted(overridable()))}"
        )
    return types_[key]


def parse_value(key: str, text: str, where: str | None = None) -> Any:
    """``text`` parsed by the declared type of field ``key`` (module docstring)."""
    where = where or f"{FLAG} {key}={text}"
    kind = _key_check(key, where)
    base, optional = _split_optional(kind)
    raw = text.strip()
    if optional and raw.lower() == "none":
        return None
    bad = ConfigError(f"{where}: {key} expects {type_text(kind)}, got {text!r}")
    if base is bool:
        if raw.lower() in _TRUE:
            return True
        if raw.lower() in _FALSE:
            return False
        raise bad
    if base is int:
        if not _INT.fullmatch(raw):
            raise bad
        return int(raw)
    if base is float:
        try:
            value = float(raw)
        except ValueError:
            raise bad from None
        if not math.isfinite(value):
            raise bad
        return value
    if base is str:
        return text
    raise ConfigError(f"{where}: {key} has type {kind}, which {FLAG} cannot parse")


def parse_model_options(texts: Iterable[str]) -> dict[str, Any]:
    """``["mode_target=soft", "latent_dim=8"]`` -> ``{"latent_dim": 8, "mode_target": "soft"}``
    (keys sorted). ConfigError for a text without ``=``, a key given twice, an unknown or
    refused key, or a value that is not of the field's type."""
    out: dict[str, Any] = {}
    for text in texts:
        key, sep, value = str(text).partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{FLAG} {text!r}: expected KEY=VALUE, e.g. {FLAG} mode_target=soft")
        if key in out:
            raise ConfigError(f"{FLAG} {text!r}: {key} is given twice")
        out[key] = parse_value(key, value, f"{FLAG} {text}")
    return dict(sorted(out.items()))


def _typed(key: str, value: Any, kind: Any) -> Any:
    """``value`` (already a Python value) checked against ``kind``; int -> float for a
    float field. ConfigError otherwise."""
    base, optional = _split_optional(kind)
    if value is None and optional:
        return None
    if base is bool and isinstance(value, bool):
        return value
    if base is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if base is float and isinstance(value, int | float) and not isinstance(value, bool):
        if math.isfinite(float(value)):
            return float(value)
    if base is str and isinstance(value, str):
        return value
    raise ConfigError(f"{FLAG} {key}={value!r}: {key} expects {type_text(kind)}")


def apply_model_options(config: TrajLLMConfig, options: Mapping[str, Any]) -> TrajLLMConfig:
    """``config`` with ``options`` set (``dataclasses.replace``: validated again; a None
    value is kept, unlike :func:`trajllm.config.preset`, which drops None overrides)."""
    return dataclasses.replace(config, **dict(options)) if options else config


def check_model_options(options: Mapping[str, Any], preset_name: str) -> dict[str, Any]:
    """The options, checked and in canonical form (typed, keys sorted): every key an
    overridable field, every value of its type, and the preset with them a valid
    :class:`TrajLLMConfig` (e.g. ``hidden`` divisible by ``num_heads``). ConfigError
    naming ``--model-option`` otherwise, before any run."""
    if not isinstance(options, Mapping):
        raise ConfigError(f"{FLAG}: model options must be a mapping, got {type(options).__name__}")
    out = {}
    for key in sorted(options):
        where = f"{FLAG} {key}={options[key]!r}"
        out[str(key)] = _typed(str(key), options[key], _key_check(str(key), where))
    if out:
        try:
            apply_model_options(preset(preset_name), out)
        except ConfigError as error:
            given = ", ".join(f"{k}={format_value(v)}" for k, v in out.items())
            raise ConfigError(f"{FLAG} {given} (preset {preset_name}): {error}") from None
    return out


def format_value(value: Any) -> str:
    """A value as ``--model-option`` takes it (``true``, ``none``, ``0.5``, ``soft``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "none"
    return str(value)


def describe(options: Mapping[str, Any]) -> str:
    """``"latent_dim=8, mode_target=soft"`` (sorted), or ``"none"``."""
    if not options:
        return "none"
    return ", ".join(f"{k}={format_value(options[k])}" for k in sorted(options))


def describe_in_effect(options: Mapping[str, Any], preset_name: str) -> str:
    """The options a Traj-LLM run of ``preset_name`` has beyond the preset's base
    (:func:`trajllm.config.identity_options`: the preset's own options and ``options``),
    described; those the preset set are named as its defaults:
    ``"mode_prior=constant_velocity, trajectory_anchor=constant_velocity (mode_prior,
    trajectory_anchor: preset tiny's defaults)"``. ``"none"`` for the base config."""
    effective = identity_options(preset_name, dict(options))
    if not effective:
        return "none"
    from_preset = [key for key in effective if key not in options]
    text = describe(effective)
    if from_preset:
        text += f" ({', '.join(from_preset)}: preset {preset_name}'s defaults)"
    return text


def identity_suffix(options: Mapping[str, Any]) -> str:
    """The run-name suffix of a Traj-LLM run with these options: ``""`` without any (the
    name is the one runs had before model options existed), else ``"-mo"`` + the first 8
    hex digits of ``sha256(json.dumps(options, sort_keys=True))`` (typed values, so
    ``1`` and ``1.0`` for a float field are the same run)."""
    if not options:
        return ""
    text = json.dumps(dict(options), sort_keys=True)
    return "-mo" + hashlib.sha256(text.encode()).hexdigest()[:8]


__all__ = [
    "FLAG",
    "REFUSED",
    "apply_model_options",
    "check_model_options",
    "describe",
    "describe_in_effect",
    "field_types",
    "format_value",
    "identity_suffix",
    "overridable",
    "parse_model_options",
    "parse_value",
    "type_text",
]
