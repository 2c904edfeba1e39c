"""A run folder read back for evaluation, checked before it is used: config.json's
values by schema (:func:`checked_run_config`), its agreement with the model the
checkpoint holds (:func:`check_record_matches_checkpoint`), and the model rebuilt from
the checkpoint's own config (:func:`rebuild_model`).

config.json is plain text anyone can edit; the checkpoint stores the model config it was
built with (``model_name``, ``model_config``). A run's labels (model, variant, preset,
backbone) and its caps, seed and K are read from config.json, so a config.json whose
settings do not give the checkpoint's model, or whose values no run could have, is
refused with one line naming the file and the field.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from torch import nn

from trajbench.core.errors import DataError, TrajbenchError
from trajbench.eval.run_record import CONFIG_FILE, RunRecord
from trajbench.harness.experiment.config import RunConfig
from trajbench.harness.experiment.models import _factory
from trajbench.harness.experiment.validation import check_run_values

_SHOWN_DIFFERENCES = 3
_ABSENT = object()  # a key one config has and the other lacks


def record_field_name(record: RunRecord) -> Callable[[str], str]:
    """How a run field is named in config.json: ``seed`` -> ``run.seed``,
    ``training.threads`` -> ``run.training.threads`` (``run.threads`` in a record that
    stores the training options flat)."""

    def name(key: str) -> str:
        if key.startswith("training."):
            own = key.removeprefix("training.")
            return f"run.{own}" if own in record.run else f"run.{key}"
        return f"run.{key}"

    return name


def checked_run_config(run_dir: Path, record: RunRecord) -> RunConfig:
    """config.json's ``run`` entry as a :class:`RunConfig` whose every value passed
    :func:`~trajbench.harness.experiment.validation.check_run_values` (the checks of
    ``train``'s own options: types, ranges, known names), the machine and the data aside.
    DataError naming config.json and the field otherwise."""
    path = run_dir / CONFIG_FILE
    values = dict(record.run)
    training = values.get("training")
    if training is not None and not isinstance(training, Mapping):
        raise DataError(f"{path}: run.training is {type(training).__name__}, not an object")
    values.setdefault("out", str(run_dir))
    values.setdefault("shards", str(record.data.get("shards", "")))
    try:
        config = RunConfig.from_dict(values)
        check_run_values(config, record_field_name(record))
    except TrajbenchError as error:
        raise DataError(f"{path}: {error}") from None
    except (TypeError, ValueError) as error:  # a missing or malformed field
        raise DataError(f"{path}: run: {error}") from None
    if not isinstance(record.model.get("backbone"), str):
        raise DataError(f"{path}: model.backbone is missing or not text")
    return config


def check_record_matches_checkpoint(
    run_dir: Path, record: RunRecord, config: RunConfig, payload: Mapping[str, Any], where: Path
) -> None:
    """DataError naming config.json and the fields when config.json disagrees with the
    checkpoint ``where``: ``run.model`` and ``model.name`` against its ``model_name``,
    ``model.config`` against its ``model_config``, and the model config (and backbone
    label) that the run's settings give (:func:`~.models.register_model`'s ``expected``,
    on the checkpoint's time grid) against the one it was built with."""
    path = run_dir / CONFIG_FILE
    stored_name = payload["model_name"]
    stored = _plain(payload["model_config"])
    if config.model != stored_name:
        raise DataError(
            f"{path}: run.model is {config.model!r} but {where} holds a {stored_name!r} model"
        )
    if "name" in record.model and record.model["name"] != stored_name:
        raise DataError(
            f"{path}: model.name is {record.model['name']!r} but {where} holds a "
            f"{stored_name!r} model"
        )
    if "config" in record.model:
        differing = _differences(_plain(record.model["config"]), stored)
        if differing:
            keys = ", ".join(f"model.config.{key}" for key, _, _ in differing)
            raise DataError(
                f"{path}: {keys}: not the model config {where} was built with "
                f"({_details(differing)})"
            )
    expected = _factory(stored_name).expected
    if expected is None:  # a registered model without the check (a test stand-in)
        return
    try:
        ours, backbone = expected(config, stored)
    except (TrajbenchError, TypeError, ValueError) as error:
        raise DataError(f"{path}: the run's settings give no model ({error})") from None
    differing = _differences(_plain(ours), stored)
    if differing:
        # the fields that set one key first, then the preset's many
        differing.sort(key=lambda item: _run_field(item[0], config) == _PRESET_FIELD)
        fields = list(dict.fromkeys(_run_field(key, config) for key, _, _ in differing))
        raise DataError(
            f"{path}: {', '.join(fields)}: the model these settings give is not the one "
            f"{where} was built with ({_details(differing)})"
        )
    if record.model["backbone"] != backbone:
        raise DataError(
            f"{path}: model.backbone is {record.model['backbone']!r} but {where}'s model "
            f"carries {backbone!r}"
        )


def rebuild_model(payload: Mapping[str, Any], where: Path) -> nn.Module:
    """The checkpoint's model rebuilt from its own ``model_name`` and ``model_config``
    (weights not loaded yet); DataError naming the file when the config builds nothing."""
    try:
        return _factory(str(payload["model_name"])).rebuild(payload["model_config"])
    except (TrajbenchError, TypeError, ValueError, KeyError) as error:
        raise DataError(f"{where}: its model_config builds no model ({error})") from None


def _plain(values: Any) -> dict[str, Any]:
    """A JSON object as stored (tuples -> lists), to compare configs key by key."""
    if not isinstance(values, Mapping):
        return {}
    plain: dict[str, Any] = json.loads(json.dumps(dict(values), default=str))
    return plain


def _differences(ours: Mapping[str, Any], theirs: Mapping[str, Any]) -> list[tuple[str, Any, Any]]:
    """(key, config.json's value, the checkpoint's value) for every key whose values differ."""
    keys = list(dict.fromkeys([*ours, *theirs]))
    return [
        (key, ours.get(key, _ABSENT), theirs.get(key, _ABSENT))
        for key in keys
        if ours.get(key, _ABSENT) != theirs.get(key, _ABSENT)
    ]


def _details(differing: list[tuple[str, Any, Any]]) -> str:
    def show(value: Any) -> str:
        return "absent" if value is _ABSENT else repr(value)

    shown = [
        f"{key}: {show(ours)} from config.json, {show(theirs)} in the checkpoint"
        for key, ours, theirs in differing[:_SHOWN_DIFFERENCES]
    ]
    more = len(differing) - _SHOWN_DIFFERENCES
    return "; ".join(shown) + (f"; and {more} more" if more > 0 else "")


_PRESET_FIELD = "run.training.preset"
# model-config keys that one run field sets (the others come from the preset)
_RUN_FIELD = {"variant": "variant", "num_modes": "k", "k": "k", "seed": "seed", "top_c": "top_c"}


def _run_field(key: str, config: RunConfig) -> str:
    """The config.json field that decides model-config field ``key``."""
    if key in _RUN_FIELD:
        return f"run.{_RUN_FIELD[key]}"
    if key in config.training.model_options:
        return "run.training.model_options"
    if key in ("backbone", "backbone_path") and getattr(config.training, key) is not None:
        return f"run.training.{key}"
    return _PRESET_FIELD


__all__ = ["check_record_matches_checkpoint", "checked_run_config", "rebuild_model"]
