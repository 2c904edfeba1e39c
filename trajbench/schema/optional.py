"""The optional columns of schema 2.0: agent state and labels a source has, others lack.

A converter writes an optional column when its source has the values (AV2: headings,
velocities, track categories, the neighbours' futures, lane successors and types;
ScenarioNet and nuScenes: the agents' sizes); a shard holds a column for every row or
for none, and a column a shard lacks is unknown for all its samples (AV2 gives no
sizes: its shards have no size columns). Shapes (N neighbours, L lane segments, H
history and F future steps of the shard's time grid), in the sample frame:

=======================  ============  =============================================
column                   type          meaning (shape after reshaping)
=======================  ============  =============================================
target_heading           list<f32>     [H + F] heading (rad) at each history then
                                       future step; masked like the positions
target_velocity          list<f32>     [H + F, 2] velocity (m/s), same steps
target_size              list<f32>     [2] length, width (m) of the target's box at
                                       the current step
target_category          int8          track category (see TRACK_CATEGORIES), -1 none
neighbor_category        list<int8>    [N] track category of each neighbour
neighbor_size            list<f32>     [N, 2] length, width (m) of each neighbour's
                                       box at the current step
neighbor_future          list<f32>     [N, F, 2] neighbours' futures (multi-agent
                                       scoring), 0 where masked
neighbor_future_mask     list<bool>    [N, F] True where a future point exists
lane_successor           list<i32>     [L] index of a successor segment, -1 none
lane_type                list<int8>    [L] lane type code (see LANE_TYPES), -1 none
=======================  ============  =============================================

The ``list<f32>`` columns hold ``float64`` in a shard of that float type
(:mod:`trajbench.schema.precision`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa

from trajbench.core.errors import DataError
from trajbench.schema.precision import DEFAULT_FLOAT_TYPE, numpy_float, with_float_type

# AV2's track categories (``av2.datasets.motion_forecasting.data_schema.TrackCategory``)
TRACK_CATEGORIES: dict[str, int] = {
    "TRACK_FRAGMENT": 0,
    "UNSCORED_TRACK": 1,
    "SCORED_TRACK": 2,
    "FOCAL_TRACK": 3,
}
# AV2's lane types (``av2.map.lane_segment.LaneType``)
LANE_TYPES: dict[str, int] = {"VEHICLE": 0, "BIKE": 1, "BUS": 2}

OPTIONAL_SCHEMA = pa.schema(
    [
        pa.field("target_heading", pa.list_(pa.float32())),
        pa.field("target_velocity", pa.list_(pa.float32())),
        pa.field("target_size", pa.list_(pa.float32())),
        pa.field("target_category", pa.int8(), nullable=False),
        pa.field("neighbor_category", pa.list_(pa.int8())),
        pa.field("neighbor_size", pa.list_(pa.float32())),
        pa.field("neighbor_future", pa.list_(pa.float32())),
        pa.field("neighbor_future_mask", pa.list_(pa.bool_())),
        pa.field("lane_successor", pa.list_(pa.int32())),
        pa.field("lane_type", pa.list_(pa.int8())),
    ]
)
OPTIONAL_COLUMNS = tuple(OPTIONAL_SCHEMA.names)
OPTIONAL_SCALARS = ("target_category",)  # one value per row; the others are lists
OPTIONAL_FLOAT_COLUMNS = (
    "target_heading",
    "target_velocity",
    "target_size",
    "neighbor_size",
    "neighbor_future",
)

_DTYPES: dict[str, Any] = {
    "target_heading": np.float32,
    "target_velocity": np.float32,
    "target_size": np.float32,
    "target_category": np.int8,
    "neighbor_category": np.int8,
    "neighbor_size": np.float32,
    "neighbor_future": np.float32,
    "neighbor_future_mask": np.bool_,
    "lane_successor": np.int32,
    "lane_type": np.int8,
}
_SHAPES: dict[str, Callable[[int, int, int, int], tuple[int, ...]]] = {
    "target_heading": lambda n, lanes, h, f: (h + f,),
    "target_velocity": lambda n, lanes, h, f: (h + f, 2),
    "target_size": lambda n, lanes, h, f: (2,),
    "target_category": lambda n, lanes, h, f: (),
    "neighbor_category": lambda n, lanes, h, f: (n,),
    "neighbor_size": lambda n, lanes, h, f: (n, 2),
    "neighbor_future": lambda n, lanes, h, f: (n, f, 2),
    "neighbor_future_mask": lambda n, lanes, h, f: (n, f),
    "lane_successor": lambda n, lanes, h, f: (lanes,),
    "lane_type": lambda n, lanes, h, f: (lanes,),
}


def optional_schema(float_type: str = DEFAULT_FLOAT_TYPE) -> pa.Schema:
    """``OPTIONAL_SCHEMA`` with the float list columns of ``float_type``."""
    if float_type == DEFAULT_FLOAT_TYPE:
        return OPTIONAL_SCHEMA
    return with_float_type(OPTIONAL_SCHEMA, OPTIONAL_FLOAT_COLUMNS, float_type)


def optional_dtype(name: str, float_type: str = DEFAULT_FLOAT_TYPE) -> Any:
    """The NumPy dtype of optional column ``name`` in a shard of ``float_type``."""
    return numpy_float(float_type) if name in OPTIONAL_FLOAT_COLUMNS else _DTYPES[name]


def optional_size(name: str, n: Any, lanes: Any, h: int, f: int, ones: Any = 1) -> Any:
    """How many values optional column ``name`` holds for a row of N, L, H, F: the
    product of its shape. N, L are ints (one row; ``ones`` = 1) or arrays of the rows'
    ``neighbor_count``, ``lane_count`` (``ones``: an array of ones, the size of a scalar
    column for every row), as in the core columns' sizes."""
    size = ones
    for extent in _SHAPES[name](n, lanes, h, f):
        size = size * extent
    return size


def present_optional(row: Mapping[str, Any]) -> list[str]:
    """The optional columns ``row`` holds, in schema order."""
    return [name for name in OPTIONAL_COLUMNS if name in row]


def check_optional_presence(rows: Sequence[Mapping[str, Any]], where: str) -> None:
    """Refuse rows that differ in which optional columns they hold (a shard has one set)."""
    if not rows:
        return
    first = present_optional(rows[0])
    for row in rows:
        here = present_optional(row)
        if here != first:
            raise DataError(
                f"{where}: sample {row.get('sample_id', '?')}: optional columns {here}, "
                f"the shard's first row has {first}"
            )


def optional_columns(
    rows: Sequence[Mapping[str, Any]], float_type: str = DEFAULT_FLOAT_TYPE
) -> dict[str, pa.Array]:
    """The optional columns the rows hold, as Arrow arrays (flattened row-major), the
    float ones of ``float_type``, value by value (the general path of
    :func:`trajbench.schema.tables.rows_to_table`, which builds the plain forms from
    flat buffers)."""
    if not rows:
        return {}
    out: dict[str, pa.Array] = {}
    schema = optional_schema(float_type)
    for name in present_optional(rows[0]):
        field_type = schema.field(name).type
        dtype = optional_dtype(name, float_type)
        if name == "target_category":
            values = np.fromiter((int(row[name]) for row in rows), dtype=dtype, count=len(rows))
            out[name] = pa.array(values, type=field_type)
            continue
        flat = [np.asarray(row[name], dtype=dtype).reshape(-1) for row in rows]
        offsets = np.zeros(len(flat) + 1, dtype=np.int32)
        np.cumsum([len(v) for v in flat], out=offsets[1:])
        data = np.concatenate(flat) if flat else np.zeros(0, dtype=dtype)
        out[name] = pa.ListArray.from_arrays(
            pa.array(offsets), pa.array(data, type=field_type.value_type)
        )
    return out


def reshape_optional(
    row: Mapping[str, Any],
    out: dict[str, Any],
    n: int,
    lanes: int,
    h: int,
    f: int,
    float_type: str = DEFAULT_FLOAT_TYPE,
) -> None:
    """Reshape the optional columns ``row`` holds into ``out`` (in place), floats as
    ``float_type``."""
    for name in present_optional(row):
        if name == "target_category":
            out[name] = int(row[name])
            continue
        out[name] = np.asarray(row[name], dtype=optional_dtype(name, float_type)).reshape(
            _SHAPES[name](n, lanes, h, f)
        )
