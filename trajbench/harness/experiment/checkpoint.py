"""Checkpoints: RNG states, the trainable weights (frozen ones by digest), atomic saving
and loading with ``weights_only=True``."""

from __future__ import annotations

import hashlib
import random
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from torch import nn

from trajbench import schema
from trajbench.core.errors import DataError

CHECKPOINT_FORMAT = 1


def _rng_state() -> dict[str, Any]:
    np_state = cast(tuple[Any, ...], np.random.get_state(legacy=True))
    py_version, py_state, py_gauss = random.getstate()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "name": str(np_state[0]),
            "keys": torch.from_numpy(np.asarray(np_state[1], dtype=np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": {
            "version": int(py_version),
            "state": [int(v) for v in py_state],
            "gauss": py_gauss,
        },
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(
        (
            n["name"],
            n["keys"].numpy().astype(np.uint32),
            n["pos"],
            n["has_gauss"],
            n["cached_gaussian"],
        )
    )
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _atomic_torch_save(payload: Mapping[str, Any], path: Path) -> None:
    with schema.atomic_path(path) as tmp:
        torch.save(dict(payload), tmp)


def frozen_parameter_names(model: nn.Module) -> list[str]:
    """State-dict names of the parameters that do not train (``requires_grad`` False),
    tied duplicates included."""
    return [n for n, p in model.named_parameters(remove_duplicate=False) if not p.requires_grad]


def weights_digest(model: nn.Module, names: Sequence[str]) -> str:
    """sha256 over (name, dtype, shape, bytes) of the named state-dict tensors, in order."""
    state = model.state_dict()
    digest = hashlib.sha256()
    for name in names:
        tensor = state[name].detach().cpu().contiguous()
        digest.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    return digest.hexdigest()


def checkpoint_weights(model: nn.Module, frozen: Sequence[str]) -> dict[str, torch.Tensor]:
    """The state dict without the frozen parameters (trainable parameters + buffers), on CPU.

    Frozen weights (a pretrained backbone: 15 M of MiniLM's parameters in the tiny
    preset, 124 M of GPT-2's in the paper one) never change, so checkpoints store their
    :func:`weights_digest` instead and the rebuilt model must reproduce it.
    """
    skip = set(frozen)
    return {n: t.detach().cpu().clone() for n, t in model.state_dict().items() if n not in skip}


def load_weights(model: nn.Module, payload: Mapping[str, Any], where: Path) -> None:
    """Load a checkpoint's weights into a freshly built model, checking that its frozen
    parameters are the ones the run trained with (same names and digest)."""
    frozen = list(payload["frozen"])
    if (
        frozen_parameter_names(model) != frozen
        or weights_digest(model, frozen) != payload["frozen_digest"]
    ):
        raise DataError(
            f"{where}: the rebuilt model's frozen (pretrained) weights differ from those the run "
            f"was trained with; is the same backbone / backbone_path available?"
        )
    try:
        missing, unexpected = model.load_state_dict(payload["model"], strict=False)
    except RuntimeError as error:
        raise DataError(f"{where}: the weights do not fit the rebuilt model ({error})") from None
    if unexpected or set(missing) != set(frozen):
        extra = sorted(set(missing) - set(frozen))
        raise DataError(
            f"{where}: weights do not match the model (missing {extra}, unexpected {sorted(unexpected)})"
        )


def load_checkpoint(path: Path | str) -> dict[str, Any]:
    """``torch.load(path, map_location="cpu", weights_only=True)`` with a clear error, and
    the payload checked by :func:`check_payload`."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # a truncated or foreign file: say which one
        raise DataError(f"{path}: cannot load checkpoint ({error})") from None
    check_payload(payload, path)
    return dict(payload)


# the entries every checkpoint holds, with their types (``model`` is checked by tensor)
_PAYLOAD_TYPES: dict[str, tuple[tuple[type, ...], str]] = {
    "model_name": ((str,), "text"),
    "model_config": ((Mapping,), "dict"),
    "model": ((Mapping,), "dict"),
    "frozen": ((list, tuple), "list"),
    "frozen_digest": ((str,), "text"),
}


def check_payload(payload: Any, path: Path) -> None:
    """DataError naming the file and the entry unless ``payload`` is a checkpoint: a dict
    of :data:`CHECKPOINT_FORMAT` with a text ``model_name`` and ``frozen_digest``, a dict
    ``model_config``, a list of text ``frozen``, integer ``epoch`` / ``step`` when present,
    and ``model`` a dict of tensors whose every value is finite (a NaN or infinite
    weight would give NaN predictions and metrics)."""
    if not isinstance(payload, Mapping):
        raise DataError(
            f"{path}: the checkpoint holds a {type(payload).__name__}, not a dict of entries"
        )
    if payload.get("format") != CHECKPOINT_FORMAT:
        raise DataError(
            f"{path}: checkpoint format {payload.get('format')!r}, expected {CHECKPOINT_FORMAT}"
        )
    for key, (kinds, kind_name) in _PAYLOAD_TYPES.items():
        if key not in payload:
            raise DataError(f"{path}: the checkpoint has no {key!r}")
        if not isinstance(payload[key], kinds):
            found = type(payload[key]).__name__
            raise DataError(f"{path}: the checkpoint's {key!r} is a {found}, not a {kind_name}")
    if not all(isinstance(name, str) for name in payload["frozen"]):
        raise DataError(f"{path}: the checkpoint's 'frozen' holds a name that is not text")
    for key in ("epoch", "step"):
        value = payload.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)):
            raise DataError(f"{path}: the checkpoint's {key!r} is {value!r}, not an integer")
    for name, tensor in payload["model"].items():
        if not isinstance(name, str) or not isinstance(tensor, torch.Tensor):
            raise DataError(f"{path}: the checkpoint's model entry {name!r} is not a named tensor")
        if (tensor.is_floating_point() or tensor.is_complex()) and tensor.numel():
            bad = int((~torch.isfinite(tensor)).sum())
            if bad:
                raise DataError(
                    f"{path}: weight {name!r}: {bad} of {tensor.numel()} values are not "
                    "finite (NaN or infinite)"
                )
