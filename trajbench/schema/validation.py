"""The checks of sample rows before they are written: shapes and finite coordinates.

:func:`validate_row` checks one sample (the sizes that ``neighbor_count``,
``lane_count``, P and the time grid give every column, optional ones included, and
finite floats); :func:`validate_rows` decides the same for many rows column by column
(whole-column NumPy checks of :class:`~trajbench.schema.flat.FlatRows`) and falls back
to :func:`validate_row` row by row, so that an error is the one the row check gives.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from trajbench.core.errors import DataError
from trajbench.schema.columns import COLUMNS, FLOAT_ARRAYS, FLOAT_SCALARS
from trajbench.schema.flat import FlatRows
from trajbench.schema.grid import NUSCENES_GRID, TimeGrid
from trajbench.schema.optional import (
    OPTIONAL_COLUMNS,
    OPTIONAL_FLOAT_COLUMNS,
    check_optional_presence,
    optional_size,
    present_optional,
)
from trajbench.schema.precision import DEFAULT_FLOAT_TYPE


def _core_sizes(n: Any, lanes: Any, ones: Any, points: int, grid: TimeGrid) -> dict[str, Any]:
    """The values per row of every core list column, from N, L (ints or arrays), P, H, F."""
    h, f = grid.history_steps, grid.future_steps
    return {
        "target_history": ones * (h * 2),
        "target_history_mask": ones * h,
        "target_future": ones * (f * 2),
        "target_future_mask": ones * f,
        "neighbor_id": n,
        "neighbor_type": n,
        "neighbor_history": n * (h * 2),
        "neighbor_history_mask": n * h,
        "lane_points": lanes * (points * 2),
        "lane_point_mask": lanes * points,
        "lane_token": lanes,
        "lane_is_connector": lanes,
        "lane_has_predecessor": lanes,
        "lane_predecessor": lanes,
        "lane_label": ones * f,
    }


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
        **_core_sizes(n, lanes, 1, lane_segment_points, grid),
        **{name: optional_size(name, n, lanes, h, f) for name in OPTIONAL_COLUMNS if name in row},
    }
    for name, size in expected.items():
        got = int(np.size(row[name]))
        if got != size:
            raise DataError(f"{sample}: field {name} has {got} values, expected {size}")
    for name in (*FLOAT_ARRAYS, *(c for c in OPTIONAL_FLOAT_COLUMNS if c in row)):
        values = np.asarray(row[name], dtype=np.float64)
        if values.size and not np.all(np.isfinite(values)):
            raise DataError(f"{sample}: non-finite coordinate in {name}")
    for name in FLOAT_SCALARS:
        if not np.isfinite(float(row[name])):
            raise DataError(f"{sample}: non-finite {name}")


def validate_rows(
    rows: Sequence[Mapping[str, Any]],
    lane_segment_points: int,
    where: str,
    grid: TimeGrid = NUSCENES_GRID,
    float_type: str = DEFAULT_FLOAT_TYPE,
) -> None:
    """:func:`validate_row` of every row, in order, checked column by column.

    The rows pass when every column holds its expected number of values per row
    (from ``neighbor_count``, ``lane_count`` and P) and every float is finite, which
    whole-column NumPy checks decide; otherwise (or when a column has an unusual form)
    :func:`validate_row` runs row by row and raises for the first bad row, so the
    error is the one the row-by-row check gives.
    """
    check_flat(FlatRows(rows, float_type), rows, lane_segment_points, where, grid)


def check_flat(
    flat: FlatRows,
    rows: Sequence[Mapping[str, Any]],
    lane_segment_points: int,
    where: str,
    grid: TimeGrid,
) -> None:
    """Raise what ``validate_row`` raises for the first bad row, if any row is bad
    (an optional column must be in every row or in none)."""
    check_optional_presence(rows, where)
    if rows_pass(flat, lane_segment_points, grid) and optional_pass(flat, grid):
        return
    for row in rows:
        validate_row(row, lane_segment_points, where, grid)


def rows_pass(flat: FlatRows, lane_segment_points: int, grid: TimeGrid) -> bool:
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
    for name, size in _core_sizes(n, lanes, ones, lane_segment_points, grid).items():
        column = flat.lists.get(name) if name in flat.dtypes else flat.string_lists.get(name)
        if column is None or not np.array_equal(column[1], size):
            return False
    for name in FLOAT_ARRAYS:
        column = flat.lists[name]
        assert column is not None  # checked above
        # finite after the cast to the float type implies finite before it (NaN and
        # infinity stay what they are); a value that only the cast made infinite is
        # left to validate_row, which checks the row's own values
        if not np.isfinite(column[0]).all():
            return False
    for name in FLOAT_SCALARS:
        values = flat.scalars[name]
        if values is None or not np.isfinite(values.astype(np.float64)).all():
            return False
    return True


def optional_pass(flat: FlatRows, grid: TimeGrid) -> bool:
    """Whether every row's optional columns pass :func:`validate_row`, decided column by
    column like :func:`rows_pass` (after it, for rows whose optional columns are present
    in every row): each holds its expected number of values per row, every float of the
    float columns is finite (after the cast to the shard's float type, as there)."""
    if not flat.rows or not present_optional(flat.rows[0]):
        return True
    n, lanes = flat.scalars.get("neighbor_count"), flat.scalars.get("lane_count")
    if n is None or lanes is None or n.dtype.kind not in "iu" or lanes.dtype.kind not in "iu":
        return False
    n, lanes = n.astype(np.int64), lanes.astype(np.int64)
    ones = np.ones(flat.count, dtype=np.int64)
    h, f = grid.history_steps, grid.future_steps
    for name in present_optional(flat.rows[0]):
        if name in flat.optional_scalars:
            if flat.optional_scalars[name] is None:
                return False
            continue  # one value per row: its size is 1
        column = flat.optional.get(name)
        if column is None or not np.array_equal(
            column[1], optional_size(name, n, lanes, h, f, ones)
        ):
            return False
        if name in OPTIONAL_FLOAT_COLUMNS and not np.isfinite(column[0]).all():
            return False
    return True
