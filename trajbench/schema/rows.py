"""A shard's file metadata, and its Arrow rows back as arrays of their documented shapes.

:func:`file_metadata` is what every shard records (schema version, time grid, P, the
float type where it is not the default); :func:`lane_segment_points_of`,
:func:`time_grid_of` and :func:`float_type_of` read it back; :func:`reshape_row` and
:func:`iter_samples` turn rows into arrays (``[H, 2]``, ``[N, H, 2]``, ``[L, P, 2]``, ...)
of the stored float type.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import pyarrow as pa

from trajbench.schema.columns import list_dtypes
from trajbench.schema.constants import SCHEMA_VERSION
from trajbench.schema.grid import NUSCENES_GRID, TimeGrid
from trajbench.schema.optional import reshape_optional
from trajbench.schema.precision import (
    DEFAULT_FLOAT_TYPE,
    FLOAT_TYPE_KEY,
    check_float_type,
    float_type_of_metadata,
)


def file_metadata(
    lane_segment_points: int,
    extra: Mapping[str, str] | None = None,
    grid: TimeGrid = NUSCENES_GRID,
    float_type: str = DEFAULT_FLOAT_TYPE,
) -> dict[bytes, bytes]:
    """The shard's key-value metadata: schema version, grid, P, ``extra``; the float type
    only where it is not ``float32`` (see :mod:`trajbench.schema.precision`)."""
    meta = {
        "trajbench.schema_version": SCHEMA_VERSION,
        "trajbench.history_steps": str(grid.history_steps),
        "trajbench.future_steps": str(grid.future_steps),
        "trajbench.time_step_s": repr(float(grid.step_s)),
        "trajbench.lane_segment_points": str(lane_segment_points),
    }
    if check_float_type(float_type, "shard") != DEFAULT_FLOAT_TYPE:
        meta[FLOAT_TYPE_KEY] = float_type
    meta.update(extra or {})
    return {k.encode(): v.encode() for k, v in meta.items()}


def lane_segment_points_of(table: pa.Table) -> int:
    meta = table.schema.metadata or {}
    return int(meta[b"trajbench.lane_segment_points"].decode())


def float_type_of(table: pa.Table) -> str:
    """The float type the shard's file metadata records (``float32`` when none)."""
    return float_type_of_metadata(table.schema.metadata, "shard metadata")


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
    """Yield samples with arrays reshaped to their documented shapes, floats of the
    shard's float type."""
    points = lane_segment_points_of(table)
    float_type = float_type_of(table)
    for row in table.to_pylist():
        yield reshape_row(row, points, float_type)


def reshape_row(
    row: dict[str, Any], lane_segment_points: int, float_type: str = DEFAULT_FLOAT_TYPE
) -> dict[str, Any]:
    """The row's arrays in their documented shapes, floats as ``float_type``; H and F are
    the lengths of the row's history and future masks (the shard's time grid), the
    optional columns the row holds are reshaped too."""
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
    dtypes = list_dtypes(float_type)
    out = dict(row)
    for name, shape in shapes.items():
        out[name] = np.asarray(row[name], dtype=dtypes[name]).reshape(shape)
    reshape_optional(row, out, n, lanes, h, f, float_type)
    return out
