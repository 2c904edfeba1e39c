"""The Parquet columns of sample schema v1.0 and the row <-> table conversions.

The column table (names, types, shapes, meaning) is in :mod:`trajbench.schema`'s
docstring. Here: the constants (``SCHEMA_VERSION``, ``HISTORY_STEPS``, ``FUTURE_STEPS``,
``AGENT_TYPES``, the loading caps ``MAX_AGENTS`` / ``MAX_LANES``, ...), ``ARROW_SCHEMA`` and its flattened list columns; one sample's
check (:func:`validate_row`: shapes from ``neighbor_count``, ``lane_count`` and P, finite
coordinates); sample dicts -> Arrow table (:func:`rows_to_table`, arrays flattened in
row-major order); the file metadata; and back, Arrow rows -> arrays of their documented
shapes (:func:`reshape_row`, :func:`iter_samples`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa

from trajbench.errors import DataError

SCHEMA_VERSION = "1.0"
HISTORY_STEPS = 5
FUTURE_STEPS = 12
SAMPLE_RATE_HZ = 2.0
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


def validate_row(row: Mapping[str, Any], lane_segment_points: int, where: str) -> None:
    """Check one sample's shapes and finiteness; raise :class:`DataError` naming it."""
    sample = f"{where}: sample {row.get('sample_id', '?')}"
    missing = [c for c in COLUMNS if c not in row]
    if missing:
        raise DataError(f"{sample}: missing fields {missing}")
    n, lanes = int(row["neighbor_count"]), int(row["lane_count"])
    expected = {
        "target_history": HISTORY_STEPS * 2,
        "target_history_mask": HISTORY_STEPS,
        "target_future": FUTURE_STEPS * 2,
        "target_future_mask": FUTURE_STEPS,
        "neighbor_id": n,
        "neighbor_type": n,
        "neighbor_history": n * HISTORY_STEPS * 2,
        "neighbor_history_mask": n * HISTORY_STEPS,
        "lane_points": lanes * lane_segment_points * 2,
        "lane_point_mask": lanes * lane_segment_points,
        "lane_token": lanes,
        "lane_is_connector": lanes,
        "lane_has_predecessor": lanes,
        "lane_predecessor": lanes,
        "lane_label": FUTURE_STEPS,
    }
    for name, size in expected.items():
        got = int(np.size(row[name]))
        if got != size:
            raise DataError(f"{sample}: field {name} has {got} values, expected {size}")
    for name in _FLOAT_ARRAYS:
        values = np.asarray(row[name], dtype=np.float64)
        if values.size and not np.all(np.isfinite(values)):
            raise DataError(f"{sample}: non-finite coordinate in {name}")
    for name in ("origin_x", "origin_y", "origin_yaw", "rotation"):
        if not np.isfinite(float(row[name])):
            raise DataError(f"{sample}: non-finite {name}")


def rows_to_table(rows: Sequence[Mapping[str, Any]]) -> pa.Table:
    """Build an Arrow table (ARROW_SCHEMA) from sample dicts holding numpy arrays."""
    columns: dict[str, Any] = {}
    for name in COLUMNS:
        values = [row[name] for row in rows]
        if name in _LIST_DTYPES:
            dtype = _LIST_DTYPES[name]
            flat = [np.asarray(v, dtype=dtype).reshape(-1) for v in values]
            lengths = np.array([len(v) for v in flat], dtype=np.int32)
            offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
            data = np.concatenate(flat) if flat else np.zeros(0, dtype=dtype)
            value_type = ARROW_SCHEMA.field(name).type.value_type
            columns[name] = pa.ListArray.from_arrays(
                pa.array(offsets), pa.array(data, type=value_type)
            )
        elif name in ("neighbor_id", "lane_token"):
            columns[name] = pa.array([list(v) for v in values], type=pa.list_(pa.string()))
        else:
            columns[name] = pa.array(values, type=ARROW_SCHEMA.field(name).type)
    return pa.table(columns, schema=ARROW_SCHEMA)


def file_metadata(
    lane_segment_points: int, extra: Mapping[str, str] | None = None
) -> dict[bytes, bytes]:
    meta = {
        "trajbench.schema_version": SCHEMA_VERSION,
        "trajbench.history_steps": str(HISTORY_STEPS),
        "trajbench.future_steps": str(FUTURE_STEPS),
        "trajbench.lane_segment_points": str(lane_segment_points),
    }
    meta.update(extra or {})
    return {k.encode(): v.encode() for k, v in meta.items()}


def lane_segment_points_of(table: pa.Table) -> int:
    meta = table.schema.metadata or {}
    return int(meta[b"trajbench.lane_segment_points"].decode())


def iter_samples(table: pa.Table) -> Iterable[dict[str, Any]]:
    """Yield samples with arrays reshaped to their documented shapes."""
    points = lane_segment_points_of(table)
    for row in table.to_pylist():
        yield reshape_row(row, points)


def reshape_row(row: dict[str, Any], lane_segment_points: int) -> dict[str, Any]:
    n, lanes = int(row["neighbor_count"]), int(row["lane_count"])
    shapes = {
        "target_history": (HISTORY_STEPS, 2),
        "target_history_mask": (HISTORY_STEPS,),
        "target_future": (FUTURE_STEPS, 2),
        "target_future_mask": (FUTURE_STEPS,),
        "neighbor_type": (n,),
        "neighbor_history": (n, HISTORY_STEPS, 2),
        "neighbor_history_mask": (n, HISTORY_STEPS),
        "lane_points": (lanes, lane_segment_points, 2),
        "lane_point_mask": (lanes, lane_segment_points),
        "lane_is_connector": (lanes,),
        "lane_has_predecessor": (lanes,),
        "lane_predecessor": (lanes,),
        "lane_label": (FUTURE_STEPS,),
    }
    out = dict(row)
    for name, shape in shapes.items():
        out[name] = np.asarray(row[name], dtype=_LIST_DTYPES[name]).reshape(shape)
    return out
