"""Sample dicts -> one Arrow table of the schema, built from flat NumPy buffers.

:func:`rows_to_table` builds every column at once from the buffers of
:class:`~trajbench.schema.flat.FlatRows` (a list column's values are the rows' arrays
flattened in row-major order and concatenated, with offsets ``o_0 = 0, o_{r+1} = o_r +
size_r``; a string column is its UTF-8 bytes with offsets); :func:`checked_table` is
:func:`~trajbench.schema.validation.validate_rows` then :func:`rows_to_table`,
flattening the columns once.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa

from trajbench.core.arrays import NDArrayAny
from trajbench.schema.columns import (
    COLUMNS,
    INT_SCALARS,
    STRING_COLUMNS,
    STRING_LISTS,
    arrow_schema,
    schema_with,
)
from trajbench.schema.flat import FlatRows, offsets, string_array
from trajbench.schema.grid import NUSCENES_GRID, TimeGrid
from trajbench.schema.optional import (
    optional_columns,
    optional_dtype,
    optional_schema,
    present_optional,
)
from trajbench.schema.precision import DEFAULT_FLOAT_TYPE
from trajbench.schema.validation import check_flat


def rows_to_table(
    rows: Sequence[Mapping[str, Any]], float_type: str = DEFAULT_FLOAT_TYPE
) -> pa.Table:
    """Build an Arrow table (:func:`~trajbench.schema.columns.schema_with` the optional
    columns the rows hold, float list columns of ``float_type``) from sample dicts
    holding numpy arrays.

    Each column is built at once from flat buffers: a list column's values are the
    rows' arrays flattened in row-major order and concatenated, with offsets
    ``o_0 = 0, o_{r+1} = o_r + size_r``; a string column is its UTF-8 bytes with
    offsets. A column whose values do not have the plain forms a converter writes
    (numeric arrays or lists, ``str``, lists of ``str``, Python / NumPy scalars) is
    converted value by value by pyarrow instead; both give the same table.
    """
    return _table_of(FlatRows(rows, float_type))


def checked_table(
    rows: Sequence[Mapping[str, Any]],
    lane_segment_points: int,
    where: str,
    grid: TimeGrid = NUSCENES_GRID,
    float_type: str = DEFAULT_FLOAT_TYPE,
) -> pa.Table:
    """:func:`~trajbench.schema.validation.validate_rows` then :func:`rows_to_table`,
    flattening the columns once."""
    flat = FlatRows(rows, float_type)
    check_flat(flat, rows, lane_segment_points, where, grid)
    return _table_of(flat)


def _numeric_array(data: NDArrayAny, type_: pa.DataType) -> pa.Array:
    """A pyarrow array of a 1-D NumPy array already of the type's dtype (no nulls)."""
    if pa.types.is_boolean(type_):
        buffer = pa.py_buffer(np.packbits(data, bitorder="little"))
    else:
        buffer = pa.py_buffer(np.ascontiguousarray(data))
    return pa.Array.from_buffers(type_, len(data), [None, buffer])


def _list_array(type_: pa.DataType, sizes: NDArrayAny, values: pa.Array) -> pa.Array:
    return pa.Array.from_buffers(type_, len(sizes), [None, offsets(sizes)], children=[values])


def _table_of(flat: FlatRows) -> pa.Table:
    if not flat.complete:
        raise KeyError(next(c for c in COLUMNS if c not in flat.values))
    core = arrow_schema(flat.float_type)
    columns: dict[str, Any] = {}
    for name in COLUMNS:
        field_type = core.field(name).type
        values = flat.values[name]
        column: pa.Array | None = None
        if name in flat.dtypes:
            numbers = flat.lists[name]
            if numbers is not None:
                data, sizes = numbers
                column = _list_array(field_type, sizes, _numeric_array(data, field_type.value_type))
            else:
                column = _list_column(values, flat.dtypes[name], field_type)
        elif name in STRING_LISTS:
            strings = flat.string_lists[name]
            if strings is not None:
                column = _list_array(field_type, strings[1], strings[0])
            else:
                column = pa.array([list(v) for v in values], type=field_type)
        elif name in STRING_COLUMNS:
            column = string_array(values)
            if column is None:
                column = pa.array(values, type=field_type)
        else:
            column = _scalar_array(flat.scalars[name], name, field_type)
            if column is None:
                column = pa.array(values, type=field_type)
        columns[name] = column
    optional = _optional_arrays(flat)
    if not optional:
        return pa.table(columns, schema=core)
    columns.update(optional)
    return pa.table(columns, schema=schema_with(list(optional), flat.float_type))


def _optional_arrays(flat: FlatRows) -> dict[str, pa.Array]:
    """The optional columns the rows hold, each built from its flat buffer of ``flat``
    like the core columns; a column of another form goes through
    :func:`optional_columns` (the same arrays, value by value)."""
    if not flat.rows:
        return {}
    schema = optional_schema(flat.float_type)
    out: dict[str, pa.Array] = {}
    general: dict[str, pa.Array] | None = None
    for name in present_optional(flat.rows[0]):
        type_ = schema.field(name).type
        column: pa.Array | None = None
        if pa.types.is_list(type_):
            numbers = flat.optional.get(name)
            if numbers is not None:
                data, sizes = numbers
                column = _list_array(type_, sizes, _numeric_array(data, type_.value_type))
        else:
            array = flat.optional_scalars.get(name)
            dtype = optional_dtype(name, flat.float_type)
            if array is not None and array.dtype.kind in "iu" and len(array):
                info = np.iinfo(dtype)
                if info.min <= array.min() and array.max() <= info.max:
                    column = _numeric_array(array.astype(dtype), type_)
        if column is None:
            if general is None:
                general = optional_columns(flat.rows, flat.float_type)
            column = general[name]
        out[name] = column
    return out


def _scalar_array(values: NDArrayAny | None, name: str, type_: pa.DataType) -> pa.Array | None:
    """A numeric scalar column from its array, or None where pyarrow should convert it."""
    if values is None:
        return None
    if name in INT_SCALARS:
        dtype = INT_SCALARS[name]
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
    starts = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    data = np.concatenate(flat) if flat else np.zeros(0, dtype=dtype)
    return pa.ListArray.from_arrays(pa.array(starts), pa.array(data, type=type_.value_type))
