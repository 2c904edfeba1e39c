"""The Parquet columns of sample schema v2.0: names, Arrow types, NumPy dtypes.

The column table (names, types, shapes, meaning) is in :mod:`trajbench.schema`'s
docstring. Here: ``ARROW_SCHEMA`` (the columns every shard has, with ``float32``
coordinates), :func:`arrow_schema` (the same for a shard's float type, see
:mod:`trajbench.schema.precision`) and :func:`schema_with` (followed by the optional
columns a shard holds), the NumPy dtypes of the list columns, and the groups of
columns the builders and checks treat alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow as pa

from trajbench.schema.optional import OPTIONAL_SCHEMA, optional_schema
from trajbench.schema.precision import DEFAULT_FLOAT_TYPE, numpy_float, with_float_type

STRING_COLUMNS = (
    "sample_id",
    "split",
    "source",
    "scene_name",
    "location",
    "instance_token",
    "sample_token",
    "frame",
)

ARROW_SCHEMA = pa.schema(
    [
        *(pa.field(name, pa.string(), nullable=False) for name in STRING_COLUMNS),
        pa.field("timestamp", pa.int64(), nullable=False),
        pa.field("origin_x", pa.float64(), nullable=False),
        pa.field("origin_y", pa.float64(), nullable=False),
        pa.field("origin_yaw", pa.float64(), nullable=False),
        pa.field("rotation", pa.float64(), nullable=False),
        pa.field("target_history", pa.list_(pa.float32())),
        pa.field("target_history_mask", pa.list_(pa.bool_())),
        pa.field("target_future", pa.list_(pa.float32())),
        pa.field("target_future_mask", pa.list_(pa.bool_())),
        pa.field("target_type", pa.int8(), nullable=False),
        pa.field("neighbor_count", pa.int32(), nullable=False),
        pa.field("neighbor_id", pa.list_(pa.string())),
        pa.field("neighbor_type", pa.list_(pa.int8())),
        pa.field("neighbor_history", pa.list_(pa.float32())),
        pa.field("neighbor_history_mask", pa.list_(pa.bool_())),
        pa.field("lane_count", pa.int32(), nullable=False),
        pa.field("lane_points", pa.list_(pa.float32())),
        pa.field("lane_point_mask", pa.list_(pa.bool_())),
        pa.field("lane_token", pa.list_(pa.string())),
        pa.field("lane_is_connector", pa.list_(pa.bool_())),
        pa.field("lane_has_predecessor", pa.list_(pa.bool_())),
        pa.field("lane_predecessor", pa.list_(pa.int32())),
        pa.field("lane_label", pa.list_(pa.int32())),
    ]
)

COLUMNS = tuple(ARROW_SCHEMA.names)

# the float list columns: float32 or float64 by the shard's float type
FLOAT_ARRAYS = ("target_history", "target_future", "neighbor_history", "lane_points")
FLOAT_SCALARS = ("origin_x", "origin_y", "origin_yaw", "rotation")
# every floating-point column: what :func:`check_finite` refuses NaN / infinity in
FLOAT_COLUMNS = (*FLOAT_SCALARS, *FLOAT_ARRAYS)
# dictionary-encoded on writing: the repetitive string columns
DICTIONARY_COLUMNS = [*STRING_COLUMNS, "neighbor_id", "lane_token"]
STRING_LISTS = ("neighbor_id", "lane_token")
INT_SCALARS: dict[str, Any] = {
    "timestamp": np.int64,
    "target_type": np.int8,
    "neighbor_count": np.int32,
    "lane_count": np.int32,
}

_LIST_DTYPES: dict[str, Any] = {
    "target_history": np.float32,
    "target_history_mask": np.bool_,
    "target_future": np.float32,
    "target_future_mask": np.bool_,
    "neighbor_type": np.int8,
    "neighbor_history": np.float32,
    "neighbor_history_mask": np.bool_,
    "lane_points": np.float32,
    "lane_point_mask": np.bool_,
    "lane_is_connector": np.bool_,
    "lane_has_predecessor": np.bool_,
    "lane_predecessor": np.int32,
    "lane_label": np.int32,
}


def list_dtypes(float_type: str = DEFAULT_FLOAT_TYPE) -> dict[str, Any]:
    """The NumPy dtype of every numeric list column, the float ones of ``float_type``."""
    dtype = numpy_float(float_type)
    return {name: dtype if name in FLOAT_ARRAYS else kind for name, kind in _LIST_DTYPES.items()}


def arrow_schema(float_type: str = DEFAULT_FLOAT_TYPE) -> pa.Schema:
    """``ARROW_SCHEMA`` with the float list columns of ``float_type``."""
    if float_type == DEFAULT_FLOAT_TYPE:
        return ARROW_SCHEMA
    return with_float_type(ARROW_SCHEMA, FLOAT_ARRAYS, float_type)


def schema_with(optional: Sequence[str], float_type: str = DEFAULT_FLOAT_TYPE) -> pa.Schema:
    """:func:`arrow_schema` followed by the named optional columns, in schema order."""
    names = [name for name in OPTIONAL_SCHEMA.names if name in set(optional)]
    extra = optional_schema(float_type)
    return pa.schema([*arrow_schema(float_type), *(extra.field(name) for name in names)])
