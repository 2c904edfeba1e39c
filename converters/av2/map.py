"""One AV2 map archive (``log_map_archive_<id>.json``) -> lanes and the drivable area.

Lanes: each lane segment's centreline as ``av2.map.map_api.ArgoverseStaticMap
.get_lane_segment_centerline`` computes it (:func:`centerline`), with its
predecessors, successors, lane type and intersection flag (the schema's connector
flag). Drivable area: the union of the archive's ``drivable_areas`` polygons (x, y).
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from trajbench import schema
from trajbench.converters.common import LaneInput, check_coordinates
from trajbench.core.errors import DataError

# av2.geometry.interpolate.NUM_CENTERLINE_INTERP_PTS
CENTERLINE_POINTS = 10


@functools.lru_cache(maxsize=8)
def _targets(count: int) -> np.ndarray:
    """``np.linspace(0, 1, count)``, read-only (shared between calls)."""
    targets = np.linspace(0, 1, count)
    targets.flags.writeable = False
    return targets


def interp_arc(count: int, points: np.ndarray) -> np.ndarray:
    """``count`` points equally spaced in chordal arc length along ``points`` [n, d].

    With chord lengths ``c_i = ||p_{i+1} - p_i||`` normalised to sum 1 and their
    cumulative sums ``u_0 = 0 .. u_{n-1} = 1``, the point at ``s`` in [0, 1] lies on
    the chord ``b`` with ``u_{b-1} <= s < u_b`` (``b`` clamped to 1..n-1) at
    ``p_{b-1} + (p_b - p_{b-1}) (s - u_{b-1}) / c_{b-1}``: the rule of av2's
    ``interp_arc``, in the same operations.
    """
    n = len(points)
    targets = _targets(count)
    step = np.diff(points, axis=0)
    # np.linalg.norm(step, axis=1) and np.digitize(targets, cumulative) (increasing bins),
    # in the operations they run, without their per-call checks
    chord = np.sqrt(np.add.reduce(step * step, axis=1))
    chord = chord / np.sum(chord)
    cumulative = np.zeros(len(chord) + 1)
    cumulative[1:] = np.cumsum(chord)
    bins = np.searchsorted(cumulative, targets, side="right").astype(int)
    bins[(bins <= 0) | (targets <= 0)] = 1
    bins[(bins >= n) | (targets >= 1)] = n - 1
    fraction = np.divide(targets - cumulative[bins - 1], chord[bins - 1])
    anchors = points[bins - 1, :]
    return anchors + (points[bins, :] - points[bins - 1, :]) * fraction.reshape(-1, 1)


def centerline(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The lane centreline [m, 2] from its left / right boundaries [n, 3]: av2's
    ``compute_midpoint_line``. A one-point boundary pivots: the midpoints of that point
    and every point of the other boundary; otherwise both boundaries are resampled to
    :data:`CENTERLINE_POINTS` points (:func:`interp_arc`, in 3-D) and averaged."""
    if len(left) == 1:
        return ((np.tile(left, (len(right), 1)) + right) / 2.0)[:, :2]
    if len(right) == 1:
        return ((np.tile(right, (len(left), 1)) + left) / 2.0)[:, :2]
    middle = (interp_arc(CENTERLINE_POINTS, left) + interp_arc(CENTERLINE_POINTS, right)) / 2.0
    return middle[:, :2]


@dataclass
class Av2Map:
    """The lanes (:class:`~trajbench.converters.common.LaneInput`, in the archive's order) and the
    drivable area (a shapely geometry, city frame) of one map archive."""

    lanes: list[LaneInput]
    drivable_area: shapely.Geometry


def _xyz(points: Any, where: str) -> np.ndarray:
    try:
        array = np.array([[p["x"], p["y"], p["z"]] for p in points], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as error:
        raise DataError(f"{where}: not a list of {{x, y, z}} points ({error})") from None
    if array.ndim != 2 or len(array) == 0:
        raise DataError(f"{where}: no points")
    return array


def read_map(path: Path) -> Av2Map:
    """The checked lanes and drivable area of ``path`` (see the module docstring)."""
    if not path.is_file():
        raise DataError(f"{path}: missing map file")
    try:
        data = json.loads(path.read_bytes())
    except (OSError, ValueError) as error:
        raise DataError(f"{path}: not a readable AV2 map archive ({error})") from None
    if not isinstance(data, dict) or not isinstance(data.get("lane_segments"), dict):
        raise DataError(f"{path}: not an AV2 map archive (no lane_segments object)")
    lanes: list[LaneInput] = []
    for key, lane in data["lane_segments"].items():
        where = f"{path}: lane segment {key}"
        try:
            lane_id = str(lane["id"])
            left = _xyz(lane["left_lane_boundary"], f"{where} left boundary")
            right = _xyz(lane["right_lane_boundary"], f"{where} right boundary")
            lane_type = schema.LANE_TYPES[str(lane["lane_type"])]
            predecessors = [str(v) for v in lane["predecessors"]]
            successors = [str(v) for v in lane["successors"]]
            intersection = bool(lane["is_intersection"])
        except (KeyError, TypeError) as error:
            raise DataError(f"{where}: missing or unknown field ({error})") from None
        with np.errstate(invalid="ignore", divide="ignore"):
            points = centerline(left, right)
        check_coordinates(points, f"{where} centreline")
        lanes.append(
            LaneInput(
                token=lane_id,
                points=points,
                is_connector=intersection,
                predecessors=predecessors,
                successors=successors,
                lane_type=lane_type,
            )
        )
    polygons = []
    for key, area in (data.get("drivable_areas") or {}).items():
        boundary = _xyz(area.get("area_boundary"), f"{path}: drivable area {key}")[:, :2]
        check_coordinates(boundary, f"{path}: drivable area {key}")
        if len(boundary) >= 3:
            polygons.append(shapely.make_valid(shapely.Polygon(boundary)))
    drivable = shapely.union_all(polygons) if polygons else shapely.GeometryCollection()
    return Av2Map(lanes=lanes, drivable_area=drivable)
