"""The floating-point type of a shard's coordinate and agent-state columns.

A shard stores its floating-point list columns (the positions, the lane points, the
optional heading, velocity, size and neighbours' futures) as ``float32`` (the default:
4 bytes a value, 7 significant digits, so within 1e-6 m up to 8 m from the agent and
within 4e-6 m at 64 m) or as ``float64`` (within 1e-12 m of the converter's own
double-precision value anywhere in a scene). A source whose benchmark compares
coordinates to 1e-6 m (AV2) writes ``float64``; the others keep ``float32``.

The type is recorded where it differs from the default: ``trajbench.float_type`` in the
shard's file metadata and ``float_type`` in ``manifest.json`` (absent = ``float32``,
so a ``float32`` folder carries no record of the type and its bytes do not depend on it).
Readers keep the stored type (:func:`trajbench.schema.reshape_row`); the loader hands
the model ``float32`` either way. The scalar columns (``origin_x``, ``rotation``, ...)
are ``float64`` in every shard.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
import pyarrow as pa

from trajbench.core.errors import DataError

FLOAT_TYPES = ("float32", "float64")
DEFAULT_FLOAT_TYPE = "float32"
FLOAT_TYPE_KEY = "trajbench.float_type"  # the shard file metadata key

_NUMPY: dict[str, Any] = {"float32": np.float32, "float64": np.float64}
_ARROW: dict[str, pa.DataType] = {"float32": pa.float32(), "float64": pa.float64()}


def check_float_type(value: Any, where: str) -> str:
    """``value`` when it is one of :data:`FLOAT_TYPES`; DataError naming ``where`` otherwise."""
    if value not in FLOAT_TYPES:
        raise DataError(f"{where}: float type must be one of {list(FLOAT_TYPES)}, got {value!r}")
    return str(value)


def numpy_float(float_type: str) -> Any:
    """The NumPy dtype of ``float_type`` (``np.float32`` / ``np.float64``)."""
    return _NUMPY[check_float_type(float_type, "float type")]


def with_float_type(schema: pa.Schema, names: Iterable[str], float_type: str) -> pa.Schema:
    """``schema`` with the list columns ``names`` holding ``float_type`` values."""
    value_type = _ARROW[check_float_type(float_type, "float type")]
    wanted = set(names)
    fields = [
        field.with_type(pa.list_(value_type)) if field.name in wanted else field for field in schema
    ]
    return pa.schema(fields, metadata=schema.metadata)


def float_type_of_metadata(meta: dict[bytes, bytes] | None, where: str) -> str:
    """The float type a shard's file metadata records (``float32`` when it records none)."""
    raw = (meta or {}).get(FLOAT_TYPE_KEY.encode())
    if raw is None:
        return DEFAULT_FLOAT_TYPE
    return check_float_type(raw.decode(errors="replace"), where)
