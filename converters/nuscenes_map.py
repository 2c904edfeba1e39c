"""nuScenes map expansion (v1.3): lane centrelines from arcline paths, drivable area.

Arcline paths
-------------
``arcline_path_3[token]`` describes a lane or lane connector as a list of arclines. An
arcline is a Dubins-style curve of three pieces starting at ``start_pose = (x, y, yaw)``;
piece ``j`` has length ``l_j = segment_length[j]`` and curvature ``k_j = sign_j / radius``
where ``sign_j`` is +1 for a left arc (L), -1 for a right arc (R) and 0 for the straight
(S) middle of the LSL/LSR/RSL/RSR shapes. (The nominal "straight" radius 999.999 is a
real, very wide arc for the L/R pieces.) Travelling ``t`` metres along a piece of
curvature ``k`` from pose ``(x, y, psi)`` moves, in that pose's own frame, by

    dx = sin(k t) / k,  dy = (1 - cos(k t)) / k,  dpsi = k t     (|k| >= 1e-6)
    dx = t,             dy = 0,                   dpsi = k t     (|k| <  1e-6)

An arcline of total length ``L = l_0 + l_1 + l_2`` is discretised at resolution ``r``
into ``n = max(ceil(L / r) + 1, 2)`` poses at ``s_i = i * L / (n - 1)`` (endpoints
included, spacing <= r), and a lane is the concatenation of its arclines' poses (the
joint between two arclines appears twice). These are the devkit's
``NuScenesMap.discretize_lanes`` points; ``tests/test_nuscenes_parity.py`` checks them.

Drivable area
-------------
``drivable_area[i].polygon_tokens`` name polygons ``{exterior_node_tokens, holes:
[{node_tokens}]}`` whose corners are ``node {x, y}``; the location's drivable area is
the union of all of them (holes kept).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from converters.common import LaneInput
from trajbench.errors import DataError

# piece curvature signs of each arcline shape (+1 left, -1 right, 0 straight)
ARCLINE_SIGNS: dict[str, tuple[int, int, int]] = {
    "LSL": (1, 0, 1),
    "LSR": (1, 0, -1),
    "RSL": (-1, 0, 1),
    "RSR": (-1, 0, -1),
    "LRL": (1, -1, 1),
    "RLR": (-1, 1, -1),
}
STRAIGHT_CURVATURE = 1e-6  # below this |k| a piece is treated as a line (as the devkit does)
MAP_LAYERS = ("node", "polygon", "drivable_area", "lane", "lane_connector", "arcline_path_3",
              "connectivity")


def map_path(dataroot: Path, location: str) -> Path:
    """Where the map expansion file of ``location`` lives under a dataroot."""
    return Path(dataroot) / "maps" / "expansion" / f"{location}.json"


def _piece_offset(curvature: float | np.ndarray, length: np.ndarray) -> np.ndarray:
    """Displacement (dx, dy, dpsi) after ``length`` metres on a piece, in its start frame."""
    t = np.asarray(length, dtype=np.float64)
    k = np.broadcast_to(np.asarray(curvature, dtype=np.float64), t.shape)
    straight = np.abs(k) < STRAIGHT_CURVATURE
    safe_k = np.where(straight, 1.0, k)
    dx = np.where(straight, t, np.sin(k * t) / safe_k)
    dy = np.where(straight, 0.0, (1.0 - np.cos(k * t)) / safe_k)
    return np.stack([dx, dy, k * t], axis=-1)


def _compose(pose: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Pose(s) reached by moving ``offset`` (in the frame of ``pose``); yaw wrapped to [-pi, pi)."""
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    x = pose[..., 0] + c * offset[..., 0] - s * offset[..., 1]
    y = pose[..., 1] + s * offset[..., 0] + c * offset[..., 1]
    yaw = np.mod(pose[..., 2] + offset[..., 2] + math.pi, 2 * math.pi) - math.pi
    return np.stack([x, y, yaw], axis=-1)


def discretize_arcline(arcline: Mapping[str, Any], resolution: float) -> np.ndarray:
    """Poses [n, 3] (x, y, yaw) along one arcline; see the module docstring for the rule."""
    lengths = [float(v) for v in arcline["segment_length"]]
    total = sum(lengths)  # summed left to right, as the devkit does, so n agrees exactly
    count = max(math.ceil(total / resolution) + 1, 2)
    step = total / (count - 1)
    s = np.arange(count, dtype=np.float64) * step
    signs = ARCLINE_SIGNS[arcline["shape"]]
    radius = float(arcline["radius"])
    curvature = np.array([sign / radius for sign in signs])
    # poses where pieces 1 and 2 begin
    start = np.asarray(arcline["start_pose"], dtype=np.float64)[:3]
    begin = np.empty((3, 3))
    begin[0] = start
    begin[1] = _compose(begin[0], _piece_offset(curvature[0], np.array(lengths[0])))
    begin[2] = _compose(begin[1], _piece_offset(curvature[1], np.array(lengths[1])))
    offsets = np.array([0.0, lengths[0], lengths[0] + lengths[1]])
    piece = np.where(s <= lengths[0], 0, np.where(s <= lengths[0] + lengths[1], 1, 2))
    along = np.minimum(s, total) - offsets[piece]
    return _compose(begin[piece], _piece_offset(curvature[piece], along))


def discretize_lane_poses(arclines: Sequence[Mapping[str, Any]], resolution: float) -> np.ndarray:
    """Poses [n, 3] of a lane: its arclines' poses concatenated (joints repeated)."""
    if not arclines:
        return np.zeros((0, 3))
    return np.concatenate([discretize_arcline(a, resolution) for a in arclines], axis=0)


@dataclass
class LocationMap:
    """What the converter needs of one location's map expansion file."""

    location: str
    path: Path
    lanes: list[LaneInput]
    drivable_area: shapely.Geometry


def _finite(values: Any, count: int) -> bool:
    try:
        array = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        return False
    return array.shape == (count,) and bool(np.all(np.isfinite(array)))


def _check_arcline(arcline: Any, token: str, index: int, path: Path) -> None:
    where = f"{path}: arcline_path_3[{token!r}][{index}]"
    if not isinstance(arcline, dict):
        raise DataError(f"{where}: expected an object, got {type(arcline).__name__}")
    for key in ("start_pose", "shape", "radius", "segment_length"):
        if key not in arcline:
            raise DataError(f"{where}: missing field {key!r}")
    if arcline["shape"] not in ARCLINE_SIGNS:
        raise DataError(f"{where}: unknown shape {arcline['shape']!r}; expected one of {sorted(ARCLINE_SIGNS)}")
    if not _finite(arcline["start_pose"], 3):
        raise DataError(f"{where}: start_pose must be 3 finite numbers, got {arcline['start_pose']!r}")
    if not _finite(arcline["segment_length"], 3) or min(arcline["segment_length"]) < 0:
        raise DataError(
            f"{where}: segment_length must be 3 finite lengths >= 0, got {arcline['segment_length']!r}"
        )
    radius = arcline["radius"]
    if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not math.isfinite(radius) or radius <= 0:
        raise DataError(f"{where}: radius must be a finite number > 0, got {radius!r}")


def load_map_json(path: Path) -> dict[str, Any]:
    """Read a map expansion file and check it has the layers the converter uses."""
    if not path.is_file():
        raise DataError(f"{path}: map expansion file not found")
    try:
        with open(path, "rb") as handle:
            data = json.load(handle)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise DataError(f"{path}: invalid JSON ({error})") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected a JSON object with the map layers")
    missing = [layer for layer in MAP_LAYERS if layer not in data]
    if missing:
        raise DataError(f"{path}: map expansion file lacks the layers {missing}")
    return data


def _records(data: Mapping[str, Any], layer: str, path: Path, fields: Sequence[str]) -> list[dict[str, Any]]:
    records = data[layer]
    if not isinstance(records, list):
        raise DataError(f"{path}: layer {layer!r} must be a list of records")
    for i, record in enumerate(records):
        if not isinstance(record, dict):
            raise DataError(f"{path}: {layer}[{i}] is not an object")
        for key in fields:
            if key not in record:
                raise DataError(f"{path}: {layer}[{i}] (token {record.get('token', '?')!r}) lacks field {key!r}")
    return records


def build_lanes(data: Mapping[str, Any], path: Path, resolution: float) -> list[LaneInput]:
    """Every lane and lane connector as a discretised centreline with its incoming lanes.

    Predecessors are ``connectivity[token]["incoming"]``; tokens there without a lane
    record are harmless (the lane map ignores them). A lane without an arcline path
    has no centreline and is left out, as the devkit returns no poses for it.
    """
    arclines_of = data["arcline_path_3"]
    connectivity = data["connectivity"]
    if not isinstance(arclines_of, dict) or not isinstance(connectivity, dict):
        raise DataError(f"{path}: arcline_path_3 and connectivity must be objects keyed by lane token")
    lanes: list[LaneInput] = []
    for layer, is_connector in (("lane", False), ("lane_connector", True)):
        for record in _records(data, layer, path, ("token",)):
            token = record["token"]
            arclines = arclines_of.get(token, [])
            if not isinstance(arclines, list):
                raise DataError(f"{path}: arcline_path_3[{token!r}] must be a list of arclines")
            for i, arcline in enumerate(arclines):
                _check_arcline(arcline, token, i, path)
            poses = discretize_lane_poses(arclines, resolution)
            if len(poses) == 0:
                continue
            incoming = connectivity.get(token, {}).get("incoming", []) if isinstance(
                connectivity.get(token, {}), dict) else None
            if not isinstance(incoming, list):
                raise DataError(f"{path}: connectivity[{token!r}].incoming must be a list of tokens")
            lanes.append(LaneInput(token=token, points=poses[:, :2], is_connector=is_connector,
                                   predecessors=tuple(str(t) for t in incoming)))
    return lanes


def build_drivable_area(data: Mapping[str, Any], path: Path) -> shapely.Geometry:
    """Union of every drivable_area polygon (holes kept), global metres."""
    nodes: dict[str, tuple[float, float]] = {}
    for i, node in enumerate(_records(data, "node", path, ("token", "x", "y"))):
        x, y = node["x"], node["y"]
        if not _finite([x, y], 2):
            raise DataError(f"{path}: node[{i}] (token {node['token']!r}) has a non-finite coordinate ({x!r}, {y!r})")
        nodes[node["token"]] = (float(x), float(y))
    polygons = {p["token"]: p for p in _records(data, "polygon", path, ("token", "exterior_node_tokens"))}

    def ring(tokens: Sequence[str], polygon_token: str) -> list[tuple[float, float]]:
        points = []
        for token in tokens:
            if token not in nodes:
                raise DataError(f"{path}: polygon {polygon_token!r} names node {token!r}, which does not exist")
            points.append(nodes[token])
        return points

    shapes = []
    for area in _records(data, "drivable_area", path, ("token", "polygon_tokens")):
        for polygon_token in area["polygon_tokens"]:
            record = polygons.get(polygon_token)
            if record is None:
                raise DataError(
                    f"{path}: drivable_area {area['token']!r} names polygon {polygon_token!r}, which does not exist"
                )
            shell = ring(record["exterior_node_tokens"], polygon_token)
            holes = [ring(h.get("node_tokens", []), polygon_token) for h in record.get("holes", [])]
            holes = [h for h in holes if len(h) >= 3]
            if len(shell) < 3:
                raise DataError(f"{path}: polygon {polygon_token!r} has fewer than 3 exterior nodes")
            polygon = shapely.Polygon(shell, holes)
            if not polygon.is_valid:  # self-touching rings occur in real maps; repair, keep area
                polygon = shapely.make_valid(polygon)
            shapes.append(polygon)
    if not shapes:
        return shapely.MultiPolygon()
    return shapely.union_all(shapes)


def load_location_map(dataroot: Path, location: str, resolution: float) -> LocationMap:
    """Read one location's map expansion file: lanes (discretised) and drivable area."""
    path = map_path(dataroot, location)
    data = load_map_json(path)
    lanes = build_lanes(data, path, resolution)
    for lane in lanes:
        if not np.all(np.isfinite(lane.points)):
            raise DataError(f"{path}: lane {lane.token!r} discretises to non-finite points")
    return LocationMap(location=location, path=path, lanes=lanes, drivable_area=build_drivable_area(data, path))
