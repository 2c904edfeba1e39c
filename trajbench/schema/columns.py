"""The Parquet columns of sample schema v2.0 and the row <-> table conversions.

The column table (names, types, shapes, meaning) is in :mod:`trajbench.schema`'s
docstring. Here: the constants (``SCHEMA_VERSION``, the nuScenes grid's
``HISTORY_STEPS`` / ``FUTURE_STEPS``, ``AGENT_TYPES``, the loading caps ``MAX_AGENTS`` /
``MAX_LANES``, ...), ``ARROW_SCHEMA`` (the columns every shard has) and
``OPTIONAL_SCHEMA`` (those a converter writes where its source has them), and their
flattened list columns; one sample's
check (:func:`validate_row`: shapes from ``neighbor_count``, ``lane_count`` and P, finite
coordinates) and the same check of many rows column by column (:func:`validate_rows`);
sample dicts -> Arrow table (:func:`rows_to_table`, arrays flattened in row-major order,
built from flat NumPy buffers; :func:`checked_table` = both, flattening once); the file
metadata; and back, Arrow rows -> arrays of their documented shapes
(:func:`reshape_row`, :func:`iter_samples`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from itertools import chain
from typing import Any

import numpy as np
import pyarrow as pa

from trajbench.core.arrays import NDArrayAny
from trajbench.core.errors import DataError
from trajbench.schema.grid import NUSCENES_GRID, TimeGrid
from trajbench.schema.optional import (
    OPTIONAL_COLUMNS,
    OPTIONAL_FLOAT_COLUMNS,
    OPTIONAL_SCHEMA,
    check_optional_presence,
    optional_columns,
    optional_rows_pass,
    optional_size,
    reshape_optional,
)

SCHEMA_VERSION = "2.0"
# what this trajbench reads: 1.0 shards (no time grid recorded) are on the nuScenes grid
READABLE_SCHEMA_VERSIONS = ("1.0", "2.0")
# the nuScenes grid's lengths and rate (every other grid comes from the manifest)
HISTORY_STEPS = NUSCENES_GRID.history_steps
FUTURE_STEPS = NUSCENES_GRID.future_steps
SAMPLE_RATE_HZ = NUSCENES_GRID.rate_hz
# The default caps of a loaded sample (trajbench.data.ShardDataset / collate, the training
# options, the baselines' evaluation): a shard keeps every neighbour and lane segment,
# nearest first; a batch takes the first MAX_AGENTS agents (the target included) and the
# first MAX_LANES lane segments.
MAX_AGENTS = 32
MAX_LANES = 128

AGENT_TYPES: dict[str, int] = {"vehicle": 0, "pedestrian": 1, "cyclist": 2}
AGENT_TYPE_NAMES: dict[int, str] = {v: k for k, v in AGENT_TYPES.items()}

PREDICTION_SPLITS = ("mini_train", "mini_val", "train", "train_val", "val")

_STRING_COLUMNS = (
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
        *(pa.field(name, pa.string(), nullable=False) for name in _STRING_COLUMNS),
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


def schema_with(optional: Sequence[str]) -> pa.Schema:
    """``ARROW_SCHEMA`` followed by the named optional columns, in schema order."""
    names = [name for name in OPTIONAL_SCHEMA.names if name in set(optional)]
    return pa.schema([*ARROW_SCHEMA, *(OPTIONAL_SCHEMA.field(name) for name in names)])


_DICTIONARY_COLUMNS = [*_STRING_COLUMNS, "neighbor_id", "lane_token"]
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
_FLOAT_ARRAYS = ("target_history", "target_future", "neighbor_history", "lane_points")
# every floating-point column: what :func:`check_finite` refuses NaN / infinity in
FLOAT_COLUMNS = ("origin_x", "origin_y", "origin_yaw", "rotation", *_FLOAT_ARRAYS)


def validate_row(
    row: Mapping[str, Any],
    lane_segment_points: int,
    where: str,
    grid: TimeGrid = NUSCENES_GRID,
) -> None:
    """Check one sample's shapes (H, F from ``grid``) and finiteness, optional columns
    included; raise :class:`DataError` naming it."""
    sample = f"{where}: sample {row.get('sample_id', '?')}"
    missing = [c for c in COLUMNS if c not in row]
    if missing:
        raise DataError(f"{sample}: missing fields {missing}")
    n, lanes = int(row["neighbor_count"]), int(row["lane_count"])
    h, f = grid.history_steps, grid.future_steps
    expected = {
        "target_history": h * 2,
        "target_history_mask": h,
        "target_future": f * 2,
        "target_future_mask": f,
        "neighbor_id": n,
        "neighbor_type": n,
        "neighbor_history": n * h * 2,
        "neighbor_history_mask": n * h,
        "lane_points": lanes * lane_segment_points * 2,
        "lane_point_mask": lanes * lane_segment_points,
        "lane_token": lanes,
        "lane_is_connector": lanes,
        "lane_has_predecessor": lanes,
        "lane_predecessor": lanes,
        "lane_label": f,
        **{name: optional_size(name, n, lanes, h, f) for name in OPTIONAL_COLUMNS if name in row},
    }
    for name, size in expected.items():
        got = int(np.size(row[name]))
        if got != size:
            raise DataError(f"{sample}: field {name} has {got} values, expected {size}")
    for name in (*_FLOAT_ARRAYS, *(c for c in OPTIONAL_FLOAT_COLUMNS if c in row)):
        values = np.asarray(row[name], dtype=np.float64)
        if values.size and not np.all(np.isfinite(values)):
            raise DataError(f"{sample}: non-finite coordinate in {name}")
    for name in ("origin_x", "origin_y", "origin_yaw", "rotation"):
        if not np.isfinite(float(row[name])):
            raise DataError(f"{sample}: non-finite {name}")


def rows_to_table(rows: Sequence[Mapping[str, Any]]) -> pa.Table:
    """Build an Arrow table (ARROW_SCHEMA) from sample dicts holding numpy arrays.

    Each column is built at once from flat buffers: a list column's values are the
    rows' arrays flattened in row-major order and concatenated, with offsets
    ``o_0 = 0, o_{r+1} = o_r + size_r``; a string column is its UTF-8 bytes with
    offsets. A column whose values do not have the plain forms a converter writes
    (numeric arrays or lists, ``str``, lists of ``str``, Python / NumPy scalars) is
    converted value by value by pyarrow instead; both give the same table.
    """
    return _table_of(_FlatRows.of(rows))


def validate_rows(
    rows: Sequence[Mapping[str, Any]],
    lane_segment_points: int,
    where: str,
    grid: TimeGrid = NUSCENES_GRID,
) -> None:
    """:func:`validate_row` of every row, in order, checked column by column.

    The rows pass when every column holds its expected number of values per row
    (from ``neighbor_count``, ``lane_count`` and P) and every float is finite, which
    whole-column NumPy checks decide; otherwise (or when a column has an unusual form)
    :func:`validate_row` runs row by row and raises for the first bad row, so the
    error is the one the row-by-row check gives.
    """
    _check_flat(_FlatRows.of(rows), rows, lane_segment_points, where, grid)


def checked_table(
    rows: Sequence[Mapping[str, Any]],
    lane_segment_points: int,
    where: str,
    grid: TimeGrid = NUSCENES_GRID,
) -> pa.Table:
    """:func:`validate_rows` then :func:`rows_to_table`, flattening the columns once."""
    flat = _FlatRows.of(rows)
    _check_flat(flat, rows, lane_segment_points, where, grid)
    return _table_of(flat)


_STRING_LISTS = ("neighbor_id", "lane_token")
_FLOAT_SCALARS = ("origin_x", "origin_y", "origin_yaw", "rotation")
_INT_SCALARS: dict[str, Any] = {
    "timestamp": np.int64,
    "target_type": np.int8,
    "neighbor_count": np.int32,
    "lane_count": np.int32,
}
_MAX_OFFSET = 2**31 - 1  # int32 offsets of Arrow's list and string arrays


class _FlatRows:
    """The rows' columns as flat NumPy buffers (``None`` where a column keeps pyarrow's path).

    ``lists[name]`` = (values of all rows cast to the column's dtype and concatenated;
    values per row), ``string_lists[name]`` = (all strings as one pyarrow string array;
    strings per row), ``scalars[name]``
    = one array of the rows' values; ``values[name]`` = the column as given.
    """

    def __init__(self, rows: Sequence[Mapping[str, Any]]) -> None:
        self.count = len(rows)
        self.rows = rows
        self.values: dict[str, list[Any]] = {}
        self.lists: dict[str, tuple[NDArrayAny, NDArrayAny] | None] = {}
        self.string_lists: dict[str, tuple[pa.Array, NDArrayAny] | None] = {}
        self.scalars: dict[str, NDArrayAny | None] = {}
        self.complete = True  # every row has every column
        for name in COLUMNS:
            try:
                values = [row[name] for row in rows]
            except KeyError:
                self.complete = False
                return
            self.values[name] = values
            if name in _LIST_DTYPES:
                self.lists[name] = _flat_numbers(values, _LIST_DTYPES[name])
            elif name in _STRING_LISTS:
                self.string_lists[name] = _flat_string_lists(values)
            elif name not in _STRING_COLUMNS:
                self.scalars[name] = _scalars(values)

    @classmethod
    def of(cls, rows: Sequence[Mapping[str, Any]]) -> _FlatRows:
        return cls(rows)


def _flat_numbers(values: list[Any], dtype: Any) -> tuple[NDArrayAny, NDArrayAny] | None:
    """(values of all rows cast to ``dtype`` and concatenated, values per row), or None.

    One ``np.concatenate(values, dtype=dtype, casting="unsafe")``: each row's array is
    cast as ``np.asarray(value, dtype)`` casts it and the rows are joined along their
    first axis, which needs the same trailing shape in every row, so that the values
    per row are ``len(value) * prod(trailing shape)``. None (pyarrow's value-by-value
    path) where the rows do not have that form (no rows, scalars, mixed ranks).
    """
    if not values:
        return None
    try:
        data = np.concatenate(values, dtype=dtype, casting="unsafe")
    except (TypeError, ValueError):
        return None
    if data.ndim == 0 or data.size > _MAX_OFFSET:
        return None
    per_item = int(np.prod(data.shape[1:], dtype=np.int64))
    sizes = np.fromiter(map(len, values), dtype=np.int64, count=len(values)) * per_item
    return data.reshape(-1), sizes


def _flat_string_lists(values: list[Any]) -> tuple[pa.Array, NDArrayAny] | None:
    """(string array of all strings, strings per row) of a list-of-strings column, or None.

    None unless every row's value is a list of ``str``.
    """
    if not all(type(v) is list for v in values):
        return None
    strings = _string_array(list(chain.from_iterable(values)))
    if strings is None:
        return None
    return strings, np.fromiter(map(len, values), dtype=np.int64, count=len(values))


def _scalars(values: list[Any]) -> NDArrayAny | None:
    """The values of a numeric scalar column as one 1-D array, or None."""
    try:
        array = np.asarray(values)
    except (TypeError, ValueError):
        return None
    if array.ndim != 1 or array.dtype.kind not in "iuf":
        return None
    return array


def _check_flat(
    flat: _FlatRows,
    rows: Sequence[Mapping[str, Any]],
    lane_segment_points: int,
    where: str,
    grid: TimeGrid,
) -> None:
    """Raise what ``validate_row`` raises for the first bad row, if any row is bad
    (an optional column must be in every row or in none)."""
    check_optional_presence(rows, where)
    if _rows_pass(flat, lane_segment_points, grid) and optional_rows_pass(rows, grid):
        return
    for row in rows:
        validate_row(row, lane_segment_points, where, grid)


def _rows_pass(flat: _FlatRows, lane_segment_points: int, grid: TimeGrid) -> bool:
    """Whether every row passes :func:`validate_row`, decided column by column.

    True only when it is certain: the per-row sizes equal those validate_row expects,
    every value of the float list columns and the float scalars is finite.
    """
    if not flat.complete:
        return False
    n, lanes = flat.scalars["neighbor_count"], flat.scalars["lane_count"]
    if n is None or lanes is None or n.dtype.kind not in "iu" or lanes.dtype.kind not in "iu":
        return False
    n, lanes = n.astype(np.int64), lanes.astype(np.int64)
    ones = np.ones(flat.count, dtype=np.int64)
    h, f = grid.history_steps, grid.future_steps
    expected = {
        "target_history": ones * (h * 2),
        "target_history_mask": ones * h,
        "target_future": ones * (f * 2),
        "target_future_mask": ones * f,
        "neighbor_id": n,
        "neighbor_type": n,
        "neighbor_history": n * (h * 2),
        "neighbor_history_mask": n * h,
        "lane_points": lanes * (lane_segment_points * 2),
        "lane_point_mask": lanes * lane_segment_points,
        "lane_token": lanes,
        "lane_is_connector": lanes,
        "lane_has_predecessor": lanes,
        "lane_predecessor": lanes,
        "lane_label": ones * f,
    }
    for name, size in expected.items():
        column = flat.lists.get(name) if name in _LIST_DTYPES else flat.string_lists.get(name)
        if column is None or not np.array_equal(column[1], size):
            return False
    for name in _FLOAT_ARRAYS:
        column = flat.lists[name]
        assert column is not None  # checked above
        # finite after the cast to float32 implies finite before it (NaN and infinity
        # stay what they are); a value that only the cast made infinite is left to
        # validate_row, which checks the row's own values
        if not np.isfinite(column[0]).all():
            return False
    for name in _FLOAT_SCALARS:
        values = flat.scalars[name]
        if values is None or not np.isfinite(values.astype(np.float64)).all():
            return False
    return True


def _offsets(sizes: NDArrayAny) -> pa.Buffer:
    """int32 offsets ``0, s_0, s_0 + s_1, ...`` of the per-row sizes."""
    offsets = np.zeros(len(sizes) + 1, dtype=np.int32)
    np.cumsum(sizes, out=offsets[1:])
    return pa.py_buffer(offsets)


def _string_array(values: list[Any]) -> pa.Array | None:
    """A pyarrow string array of ``values`` from their UTF-8 bytes, or None (not all str)."""
    try:
        text = "".join(values)
    except TypeError:
        return None
    if text.isascii():
        data = text.encode("ascii")
        sizes = np.fromiter(map(len, values), dtype=np.int64, count=len(values))
    else:
        try:
            encoded = [v.encode("utf-8") for v in values]
        except UnicodeEncodeError:
            return None
        data = b"".join(encoded)
        sizes = np.fromiter(map(len, encoded), dtype=np.int64, count=len(encoded))
    if len(data) > _MAX_OFFSET:
        return None
    return pa.Array.from_buffers(
        pa.string(), len(values), [None, _offsets(sizes), pa.py_buffer(data)]
    )


def _numeric_array(data: NDArrayAny, type_: pa.DataType) -> pa.Array:
    """A pyarrow array of a 1-D NumPy array already of the type's dtype (no nulls)."""
    if pa.types.is_boolean(type_):
        buffer = pa.py_buffer(np.packbits(data, bitorder="little"))
    else:
        buffer = pa.py_buffer(np.ascontiguousarray(data))
    return pa.Array.from_buffers(type_, len(data), [None, buffer])


def _list_array(type_: pa.DataType, sizes: NDArrayAny, values: pa.Array) -> pa.Array:
    return pa.Array.from_buffers(type_, len(sizes), [None, _offsets(sizes)], children=[values])


def _table_of(flat: _FlatRows) -> pa.Table:
    if not flat.complete:
        raise KeyError(next(c for c in COLUMNS if c not in flat.values))
    columns: dict[str, Any] = {}
    for name in COLUMNS:
        field_type = ARROW_SCHEMA.field(name).type
        values = flat.values[name]
        column: pa.Array | None = None
        if name in _LIST_DTYPES:
            numbers = flat.lists[name]
            if numbers is not None:
                data, sizes = numbers
                column = _list_array(field_type, sizes, _numeric_array(data, field_type.value_type))
            else:
                column = _list_column(values, _LIST_DTYPES[name], field_type)
        elif name in _STRING_LISTS:
            strings = flat.string_lists[name]
            if strings is not None:
                column = _list_array(field_type, strings[1], strings[0])
            else:
                column = pa.array([list(v) for v in values], type=field_type)
        elif name in _STRING_COLUMNS:
            column = _string_array(values)
            if column is None:
                column = pa.array(values, type=field_type)
        else:
            column = _scalar_array(flat.scalars[name], name, field_type)
            if column is None:
                column = pa.array(values, type=field_type)
        columns[name] = column
    optional = optional_columns(flat.rows)
    if not optional:
        return pa.table(columns, schema=ARROW_SCHEMA)
    columns.update(optional)
    return pa.table(columns, schema=schema_with(list(optional)))


def _scalar_array(values: NDArrayAny | None, name: str, type_: pa.DataType) -> pa.Array | None:
    """A numeric scalar column from its array, or None where pyarrow should convert it."""
    if values is None:
        return None
    if name in _INT_SCALARS:
        dtype = _INT_SCALARS[name]
        info = np.iinfo(dtype)
        if values.dtype.kind not in "iu" or (
            len(values) and (values.min() < info.min or values.max() > info.max)
        ):
            return None
        return _numeric_array(values.astype(dtype), type_)
    if values.dtype.kind != "f":
        return None
    return _numeric_array(values.astype(np.float64), type_)


def _list_column(values: list[Any], dtype: Any, type_: pa.DataType) -> pa.Array:
    """A numeric list column value by value (the general path of :func:`rows_to_table`)."""
    flat = [np.asarray(v, dtype=dtype).reshape(-1) for v in values]
    lengths = np.array([len(v) for v in flat], dtype=np.int32)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    data = np.concatenate(flat) if flat else np.zeros(0, dtype=dtype)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(data, type=type_.value_type))


def file_metadata(
    lane_segment_points: int,
    extra: Mapping[str, str] | None = None,
    grid: TimeGrid = NUSCENES_GRID,
) -> dict[bytes, bytes]:
    meta = {
        "trajbench.schema_version": SCHEMA_VERSION,
        "trajbench.history_steps": str(grid.history_steps),
        "trajbench.future_steps": str(grid.future_steps),
        "trajbench.time_step_s": repr(float(grid.step_s)),
        "trajbench.lane_segment_points": str(lane_segment_points),
    }
    meta.update(extra or {})
    return {k.encode(): v.encode() for k, v in meta.items()}


def lane_segment_points_of(table: pa.Table) -> int:
    meta = table.schema.metadata or {}
    return int(meta[b"trajbench.lane_segment_points"].decode())


def time_grid_of(table: pa.Table) -> TimeGrid:
    """The shard's time grid from its file metadata (a 1.0 shard without a recorded step
    is on the nuScenes grid)."""
    meta = table.schema.metadata or {}

    def get(key: str, default: str) -> str:
        return str(meta.get(f"trajbench.{key}".encode(), default.encode()).decode())

    return TimeGrid(
        step_s=float(get("time_step_s", repr(NUSCENES_GRID.step_s))),
        history_steps=int(get("history_steps", str(NUSCENES_GRID.history_steps))),
        future_steps=int(get("future_steps", str(NUSCENES_GRID.future_steps))),
    )


def iter_samples(table: pa.Table) -> Iterable[dict[str, Any]]:
    """Yield samples with arrays reshaped to their documented shapes."""
    points = lane_segment_points_of(table)
    for row in table.to_pylist():
        yield reshape_row(row, points)


def reshape_row(row: dict[str, Any], lane_segment_points: int) -> dict[str, Any]:
    """The row's arrays in their documented shapes; H and F are the lengths of the
    row's history and future masks (the shard's time grid), the optional columns the
    row holds are reshaped too."""
    n, lanes = int(row["neighbor_count"]), int(row["lane_count"])
    h, f = len(row["target_history_mask"]), len(row["target_future_mask"])
    shapes = {
        "target_history": (h, 2),
        "target_history_mask": (h,),
        "target_future": (f, 2),
        "target_future_mask": (f,),
        "neighbor_type": (n,),
        "neighbor_history": (n, h, 2),
        "neighbor_history_mask": (n, h),
        "lane_points": (lanes, lane_segment_points, 2),
        "lane_point_mask": (lanes, lane_segment_points),
        "lane_is_connector": (lanes,),
        "lane_has_predecessor": (lanes,),
        "lane_predecessor": (lanes,),
        "lane_label": (f,),
    }
    out = dict(row)
    for name, shape in shapes.items():
        out[name] = np.asarray(row[name], dtype=_LIST_DTYPES[name]).reshape(shape)
    reshape_optional(row, out, n, lanes, h, f)
    return out
