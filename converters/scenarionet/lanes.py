"""Vehicle lanes of a scenario: resampled centrelines, connectors, predecessors (package doc, Map)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely

from trajbench.converters.common import LaneInput, check_coordinates
from trajbench.converters.geometry import resample_polyline, wrap_angle
from trajbench.converters.scenarionet.scenario import _array, _name, _shown, _text
from trajbench.core.errors import DataError
from trajbench.core.geometry import polyline_length
from trajbench.core.io import printable

CONNECT_TOLERANCE = 0.5  # metres between a lane's end and the next lane's start
CONNECT_MAX_HEADING = math.radians(45.0)
CONNECTOR_LANE_TYPE = "LANE_SURFACE_UNSTRUCTURE"
NON_VEHICLE_LANE_TYPES = frozenset({"LANE_BIKE_LANE", "LANE_TYPE_BIKE_LANE"})
# resampled centreline points of one scenario's lanes (16 bytes each): a real scenario has
# at most a few 10^5 at 1 m; 2 lanes of 200 km at 1 m would already be 4 * 10^5
MAX_LANE_POINTS = 4_000_000
MAX_LANE_WIDTH = 100.0  # metres


@dataclass
class LaneRecord:
    token: str
    points: np.ndarray  # [n, 2] resampled centreline
    polygon: np.ndarray | None  # [m, 2]
    is_connector: bool
    entry_lanes: list[str] | None
    half_width: float | None


def _feature_type(record: Any) -> str:
    return _text(record.get("type", "")) if isinstance(record, dict) else ""


def is_vehicle_lane_type(feature_type: str) -> bool:
    """``LANE_*`` types other than bike lanes."""
    upper = feature_type.upper()
    return upper.startswith("LANE_") and upper not in NON_VEHICLE_LANE_TYPES


def _entry_lanes(value: Any, token: str, here: str) -> list[str] | None:
    """``entry_lanes``: a list (or 1-D array) of lane ids, none of them the lane itself."""
    if value is None:
        return None
    if isinstance(value, np.ndarray) and value.ndim == 1:
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        raise DataError(f"{here}: entry_lanes must be a list of lane ids, got {_shown(value)}")
    entries = [_name(t, f"{here}: entry_lanes[{i}]", allow_int=True) for i, t in enumerate(value)]
    if token in entries:
        raise DataError(f"{here}: entry_lanes names the lane itself (a loop)")
    return entries


def _half_width(value: Any, here: str) -> float | None:
    if value is None:
        return None
    width = _array(value, f"{here}: width", 2, min_cols=1)
    if not np.all(np.isfinite(width)) or np.any(np.abs(width) > MAX_LANE_WIDTH):
        raise DataError(f"{here}: width must be finite and at most {MAX_LANE_WIDTH:.0f} m")
    positive = width[width > 0]
    return float(np.mean(positive)) if positive.size else None


def lane_records(
    map_features: Mapping[str, Any], resolution: float, where: str
) -> list[LaneRecord]:
    """Every vehicle lane of a scenario, sorted by token, centreline resampled.

    The resampled points are counted before they are made: more than
    :data:`MAX_LANE_POINTS` in one scenario is refused.
    """
    raw_lanes = []
    planned_points = 0
    for token in sorted(map_features):
        record = map_features[token]
        if not is_vehicle_lane_type(_feature_type(record)):
            continue
        here = f"{where}: map feature {printable(token)}"
        if "polyline" not in record:
            raise DataError(f"{here}: lane without a polyline")
        polyline = _array(record["polyline"], f"{here}: polyline", 2, min_cols=2)[:, :2]
        if len(polyline) == 0:
            continue
        if not np.all(np.isfinite(polyline)):
            raise DataError(f"{here}: non-finite centreline point")
        check_coordinates(polyline, f"{here}: polyline")
        planned_points += int(np.ceil(polyline_length(polyline) / resolution)) + 1
        if planned_points > MAX_LANE_POINTS:
            raise DataError(
                f"{here}: the lanes resample to more than {MAX_LANE_POINTS} points at "
                f"{resolution} m (the limit per scenario); the lanes are implausibly long "
                "or --lane-resolution too fine"
            )
        polygon = None
        if record.get("polygon") is not None:
            polygon = _array(record["polygon"], f"{here}: polygon", 2, min_cols=2)[:, :2]
            check_coordinates(polygon, f"{here}: polygon")
            polygon = polygon if len(polygon) >= 3 else None
        half_width = _half_width(record.get("width"), here)
        entry = _entry_lanes(record.get("entry_lanes"), token, here)
        raw_lanes.append((token, record, polyline, polygon, entry, half_width))
    any_polygon = any(polygon is not None for _, _, _, polygon, _, _ in raw_lanes)
    lanes = []
    for token, record, polyline, polygon, entry, half_width in raw_lanes:
        connector = (
            _feature_type(record).upper() == CONNECTOR_LANE_TYPE
            or (any_polygon and polygon is None)
            or bool(record.get("interpolating", False))
        )
        lanes.append(
            LaneRecord(
                token=token,
                points=resample_polyline(polyline, resolution),
                polygon=polygon,
                is_connector=connector,
                entry_lanes=entry,
                half_width=half_width,
            )
        )
    return lanes


def _direction(vector: np.ndarray) -> float:
    return float(np.arctan2(vector[1], vector[0]))


def geometric_predecessors(
    lanes: Sequence[tuple[str, np.ndarray]],
    tolerance: float = CONNECT_TOLERANCE,
    max_heading: float = CONNECT_MAX_HEADING,
) -> dict[str, list[str]]:
    """Incoming lanes from geometry: ``{lane: [lanes that end where it starts]}``.

    Lane A precedes lane B iff ``||end(A) - start(B)|| <= tolerance`` and the heading of
    A's last piece and of B's first piece differ by at most ``max_heading`` (wrapped).
    Several predecessors (a lane fed by a straight and a turning connector) are ordered
    by heading change, straightest first, then distance, then token; the lane map keeps
    the first.
    """
    usable = [(token, np.asarray(pts, np.float64)) for token, pts in lanes if len(pts) >= 2]
    result: dict[str, list[str]] = {token: [] for token, _ in lanes}
    if not usable:
        return result
    starts = shapely.points(np.array([pts[0] for _, pts in usable]))
    ends = shapely.points(np.array([pts[-1] for _, pts in usable]))
    tree = shapely.STRtree(starts)
    end_index, start_index = tree.query(ends, predicate="dwithin", distance=tolerance)
    found: dict[str, list[tuple[float, float, str]]] = {}
    for a, b in zip(end_index.tolist(), start_index.tolist(), strict=True):
        if a == b:
            continue
        token_a, pts_a = usable[a]
        token_b, pts_b = usable[b]
        turn = abs(
            float(wrap_angle(_direction(pts_b[1] - pts_b[0]) - _direction(pts_a[-1] - pts_a[-2])))
        )
        if turn > max_heading:
            continue
        gap = float(np.linalg.norm(pts_a[-1] - pts_b[0]))
        found.setdefault(token_b, []).append((turn, gap, token_a))
    for token_b, candidates in found.items():
        result[token_b] = [token for _, _, token in sorted(candidates)]
    return result


def build_lane_inputs(lanes: Sequence[LaneRecord]) -> tuple[list[LaneInput], str]:
    """Lane inputs for :class:`LaneMap` and the connectivity method used."""
    if any(lane.entry_lanes is not None for lane in lanes):
        method = "entry_lanes"
        predecessors = {lane.token: list(lane.entry_lanes or []) for lane in lanes}
    else:
        method = "geometry"
        predecessors = geometric_predecessors([(lane.token, lane.points) for lane in lanes])
    inputs = [
        LaneInput(
            token=lane.token,
            points=lane.points,
            is_connector=lane.is_connector,
            predecessors=tuple(predecessors.get(lane.token, ())),
        )
        for lane in lanes
    ]
    return inputs, method
