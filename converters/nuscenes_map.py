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

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import chain
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from trajbench.converters.common import COORDINATE_LIMIT, LaneInput, check_coordinates
from trajbench.core.errors import DataError
from trajbench.core.io import check_file_name, parse_json_text, printable, read_regular_bytes

# piece curvature signs of each arcline shape (+1 left, -1 right, 0 straight)
ARCLINE_SIGNS: dict[str, tuple[int, int, int]] = {
    "LSL": (1, 0, 1),
    "LSR": (1, 0, -1),
    "RSL": (-1, 0, 1),
    "RSR": (-1, 0, -1),
    "LRL": (1, -1, 1),
    "RLR": (-1, 1, -1),
}
# discretised poses of one location's lanes (about 130 bytes each while they are made):
# the largest real map gives a few 10^5 at 1 m
MAX_MAP_POINTS = 10_000_000
STRAIGHT_CURVATURE = 1e-6  # below this |k| a piece is treated as a line (as the devkit does)
MAP_LAYERS = (
    "node",
    "polygon",
    "drivable_area",
    "lane",
    "lane_connector",
    "arcline_path_3",
    "connectivity",
)


def map_path(dataroot: Path, location: str) -> Path:
    """Where the map expansion file of ``location`` lives under a dataroot; ``location``
    (from ``log.json``) must be a plain file name."""
    check_file_name(location, "location", str(Path(dataroot) / "maps" / "expansion"))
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


def discretize_arclines(
    arclines: Sequence[Mapping[str, Any]], resolution: float
) -> tuple[np.ndarray, np.ndarray]:
    """Poses of many arclines at once: ([sum n_a, 3] (x, y, yaw) in order, counts n_a).

    See the module docstring for the rule; the arclines must be valid (see
    :func:`check_arclines`).
    """
    if not arclines:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    lengths = np.array([a["segment_length"] for a in arclines], dtype=np.float64).reshape(-1, 3)
    # summed left to right, as the devkit does, so the point counts agree exactly
    total = (lengths[:, 0] + lengths[:, 1]) + lengths[:, 2]
    wanted = float(np.sum(np.ceil(total / resolution) + 1))
    if wanted > MAX_MAP_POINTS:
        raise DataError(
            f"the arclines discretise to {wanted:.3g} poses at {resolution} m, more than the "
            f"limit of {MAX_MAP_POINTS} per map (implausibly long segment_length, or "
            "--lane-resolution too fine)"
        )
    counts = np.maximum(np.ceil(total / resolution).astype(np.int64) + 1, 2)
    step = total / (counts - 1)
    signs = np.array([ARCLINE_SIGNS[a["shape"]] for a in arclines], dtype=np.float64)
    curvature = (
        signs / np.array([a["radius"] for a in arclines], dtype=np.float64)[:, None]
    )  # [A, 3]
    # poses where the three pieces of each arcline begin [A, 3, 3]
    begin = np.empty((len(arclines), 3, 3))
    begin[:, 0] = np.array([a["start_pose"] for a in arclines], dtype=np.float64).reshape(-1, 3)
    begin[:, 1] = _compose(begin[:, 0], _piece_offset(curvature[:, 0], lengths[:, 0]))
    begin[:, 2] = _compose(begin[:, 1], _piece_offset(curvature[:, 1], lengths[:, 1]))
    owner = np.repeat(np.arange(len(arclines)), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    s = (np.arange(len(owner)) - first[owner]) * step[owner]  # i * L / (n - 1)
    l0, l1 = lengths[owner, 0], lengths[owner, 1]
    piece = np.where(s <= l0, 0, np.where(s <= l0 + l1, 1, 2))
    offsets = np.stack([np.zeros_like(l0), l0, l0 + l1], axis=1)
    along = np.minimum(s, total[owner]) - offsets[np.arange(len(owner)), piece]
    poses = _compose(begin[owner, piece], _piece_offset(curvature[owner, piece], along))
    return poses, counts


def discretize_arcline(arcline: Mapping[str, Any], resolution: float) -> np.ndarray:
    """Poses [n, 3] (x, y, yaw) along one arcline."""
    return discretize_arclines([arcline], resolution)[0]


def discretize_lane_poses(arclines: Sequence[Mapping[str, Any]], resolution: float) -> np.ndarray:
    """Poses [n, 3] of a lane: its arclines' poses concatenated (joints repeated)."""
    return discretize_arclines(arclines, resolution)[0]


@dataclass
class LocationMap:
    """What the converter needs of one location's map expansion file."""

    location: str
    path: Path
    lanes: list[LaneInput]
    drivable_area: shapely.Geometry


def _finite(values: Any, count: int) -> bool:
    """``values`` is a list of ``count`` finite numbers (not strings, not booleans)."""
    if not isinstance(values, (list, tuple)) or len(values) != count:
        return False
    if not all(type(v) in (int, float) for v in values):
        return False
    return bool(np.all(np.isfinite(np.asarray(values, dtype=np.float64))))


def _check_arcline(arcline: Any, token: str, index: int, path: Path) -> None:
    where = f"{path}: arcline_path_3[{token!r}][{index}]"
    if not isinstance(arcline, dict):
        raise DataError(f"{where}: expected an object, got {type(arcline).__name__}")
    for key in ("start_pose", "shape", "radius", "segment_length"):
        if key not in arcline:
            raise DataError(f"{where}: missing field {key!r}")
    if arcline["shape"] not in ARCLINE_SIGNS:
        raise DataError(
            f"{where}: unknown shape {arcline['shape']!r}; expected one of {sorted(ARCLINE_SIGNS)}"
        )
    if not _finite(arcline["start_pose"], 3):
        raise DataError(
            f"{where}: start_pose must be 3 finite numbers, got {arcline['start_pose']!r}"
        )
    if not _finite(arcline["segment_length"], 3) or min(arcline["segment_length"]) < 0:
        raise DataError(
            f"{where}: segment_length must be 3 finite lengths >= 0, got {arcline['segment_length']!r}"
        )
    radius = arcline["radius"]
    if (
        isinstance(radius, bool)
        or not isinstance(radius, (int, float))
        or not math.isfinite(radius)
        or radius <= 0
    ):
        raise DataError(f"{where}: radius must be a finite number > 0, got {radius!r}")


def check_arclines(arclines: Sequence[tuple[str, int, Any]], path: Path) -> None:
    """Check (lane token, index, arcline) triples; the first bad arcline is named."""
    records = [arcline for _, _, arcline in arclines]
    try:
        fine = all(type(a) is dict for a in records) and all(
            a["shape"] in ARCLINE_SIGNS for a in records
        )
        radii = [a["radius"] for a in records]
        fine = fine and set(map(type, radii)) <= {int, float}
        for key in ("start_pose", "segment_length"):
            values = [a[key] for a in records]
            fine = fine and all(type(v) is list and len(v) == 3 for v in values)
            fine = fine and set(map(type, (x for v in values for x in v))) <= {int, float}
            array = np.array(values, dtype=np.float64).reshape(-1, 3)
            fine = (
                fine
                and bool(np.isfinite(array).all())
                and (key != "segment_length" or bool((array >= 0).all()))
            )
        radius = np.array(radii, dtype=np.float64)
        fine = fine and bool(np.isfinite(radius).all() and (radius > 0).all())
    except (KeyError, TypeError, ValueError):
        fine = False
    if fine:
        return
    for token, index, arcline in arclines:
        _check_arcline(arcline, token, index, path)
    raise DataError(f"{path}: malformed arcline_path_3 record")


def load_map_json(path: Path) -> dict[str, Any]:
    """Read a map expansion file and check it has the layers the converter uses."""
    data = parse_json_text(
        read_regular_bytes(path, "map expansion file"), str(path), "map", short=True
    )
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected a JSON object with the map layers")
    missing = [layer for layer in MAP_LAYERS if layer not in data]
    if missing:
        raise DataError(f"{path}: map expansion file lacks the layers {missing}")
    return data


def _records(
    data: Mapping[str, Any], layer: str, path: Path, fields: Sequence[str]
) -> list[dict[str, Any]]:
    records = data[layer]
    if not isinstance(records, list):
        raise DataError(f"{path}: layer {layer!r} must be a list of records")
    if _plain_records(records, fields):
        return records
    for i, record in enumerate(records):
        if not isinstance(record, dict):
            raise DataError(f"{path}: {layer}[{i}] is not an object")
        for key in fields:
            if key not in record:
                raise DataError(
                    f"{path}: {layer}[{i}] (token {_shown(record.get('token', '?'))}) lacks field {key!r}"
                )
        token = record.get("token")
        if not isinstance(token, str):
            raise DataError(f"{path}: {layer}[{i}]: token must be a string, got {_shown(token)}")
        for key in fields:
            kind = _FIELD_KINDS.get(key)
            if kind == "tokens" and not _tokens(record[key]):
                raise DataError(
                    f"{path}: {layer}[{i}] (token {_shown(token)}): {key} must be a list of "
                    f"tokens (strings), got {_shown(record[key])}"
                )
    return records


# the field kinds _records checks (besides ``token``): lists of tokens
_FIELD_KINDS = {"polygon_tokens": "tokens", "exterior_node_tokens": "tokens"}


def _plain_records(records: list[Any], fields: Sequence[str]) -> bool:
    """Whether every record passes :func:`_records`' checks, decided a field at a time
    (exact types: a dict, every field, a ``str`` token, lists of ``str`` for the token
    fields). False where any record may not (then the record-by-record loop decides and
    names the first bad one)."""
    if not set(map(type, records)) <= {dict}:
        return False
    try:
        columns = {key: [record[key] for record in records] for key in {"token", *fields}}
    except KeyError:
        return False
    if not set(map(type, columns["token"])) <= {str}:
        return False
    for key in fields:
        if _FIELD_KINDS.get(key) == "tokens":
            values = columns[key]
            if not set(map(type, values)) <= {list}:
                return False
            if not set(map(type, chain.from_iterable(values))) <= {str}:
                return False
    return True


def _tokens(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(t, str) for t in value)


def _shown(value: Any) -> str:
    text = repr(value)
    return printable(text if len(text) <= 80 else text[:80] + "...")


def _holes(record: Mapping[str, Any], path: Path) -> list[list[str]]:
    """A polygon's ``holes``: a list of ``{node_tokens: [token, ...]}``."""
    holes = record.get("holes", [])
    where = f"{path}: polygon {_shown(record['token'])}"
    if not isinstance(holes, list):
        raise DataError(f"{where}: holes must be a list of objects, got {_shown(holes)}")
    rings: list[list[str]] = []
    for j, hole in enumerate(holes):
        tokens = hole.get("node_tokens", []) if isinstance(hole, dict) else None
        if tokens is None or not _tokens(tokens):
            raise DataError(f"{where}: holes[{j}] must be an object with a node_tokens list")
        rings.append(tokens)
    return rings


def build_lanes(data: Mapping[str, Any], path: Path, resolution: float) -> list[LaneInput]:
    """Every lane and lane connector as a discretised centreline with its incoming lanes.

    Predecessors are ``connectivity[token]["incoming"]``; tokens there without a lane
    record are harmless (the lane map ignores them). A lane without an arcline path
    has no centreline and is left out, as the devkit returns no poses for it.
    """
    arclines_of = data["arcline_path_3"]
    connectivity = data["connectivity"]
    if not isinstance(arclines_of, dict) or not isinstance(connectivity, dict):
        raise DataError(
            f"{path}: arcline_path_3 and connectivity must be objects keyed by lane token"
        )
    wanted: list[tuple[str, bool, int]] = []  # token, is connector, number of arclines
    arclines: list[tuple[str, int, Any]] = []
    seen: set[str] = set()
    for layer, is_connector in (("lane", False), ("lane_connector", True)):
        for record in _records(data, layer, path, ("token",)):
            token = record["token"]
            paths = arclines_of.get(token, [])
            if token in seen:
                raise DataError(f"{path}: {layer} token {_shown(token)} appears twice")
            seen.add(token)
            if not isinstance(paths, list):
                raise DataError(f"{path}: arcline_path_3[{token!r}] must be a list of arclines")
            wanted.append((token, is_connector, len(paths)))
            arclines.extend((token, i, arcline) for i, arcline in enumerate(paths))
    check_arclines(arclines, path)
    try:
        poses, counts = discretize_arclines([a for _, _, a in arclines], resolution)
    except DataError as error:
        raise DataError(f"{path}: {error}") from None
    ends = np.cumsum(counts)
    lanes: list[LaneInput] = []
    first_arcline = 0
    for token, is_connector, count in wanted:
        if count == 0:
            continue
        start = int(ends[first_arcline - 1]) if first_arcline else 0
        stop = int(ends[first_arcline + count - 1])
        first_arcline += count
        links = connectivity.get(token, {})
        incoming = links.get("incoming", []) if isinstance(links, dict) else None
        if incoming is None or not _tokens(incoming):
            raise DataError(f"{path}: connectivity[{token!r}].incoming must be a list of tokens")
        lanes.append(
            LaneInput(
                token=token,
                points=poses[start:stop, :2],
                is_connector=is_connector,
                predecessors=tuple(str(t) for t in incoming),
            )
        )
    return lanes


def build_drivable_area(data: Mapping[str, Any], path: Path) -> shapely.Geometry:
    """Union of every drivable_area polygon (holes kept), global metres."""
    records = _records(data, "node", path, ("token", "x", "y"))
    xs, ys = [n["x"] for n in records], [n["y"] for n in records]
    numeric = set(map(type, xs)) | set(map(type, ys)) <= {int, float}
    coordinates = np.array([xs, ys], dtype=np.float64).T if numeric else np.zeros((len(records), 2))
    finite = np.isfinite(coordinates).all(axis=1) if numeric else np.zeros(len(records), bool)
    if not finite.all():
        i = (
            int(np.flatnonzero(~finite)[0])
            if numeric
            else next(i for i, n in enumerate(records) if not _finite([n["x"], n["y"]], 2))
        )
        node = records[i]
        raise DataError(
            f"{path}: node[{i}] (token {node['token']!r}) has a non-finite coordinate ({node['x']!r}, {node['y']!r})"
        )
    far = np.flatnonzero(np.abs(coordinates).max(axis=1, initial=0.0) > COORDINATE_LIMIT)
    if len(far):
        node = records[int(far[0])]
        raise DataError(
            f"{path}: node[{int(far[0])}] (token {node['token']!r}) at ({node['x']!r}, {node['y']!r}) "
            f"is outside the supported range |x|, |y| <= {COORDINATE_LIMIT:.0f} m"
        )
    # node token -> row of ``coordinates`` (a repeated token: its last record, as a dict keeps)
    node_row = dict(zip((n["token"] for n in records), range(len(records)), strict=True))
    polygons = {
        p["token"]: p for p in _records(data, "polygon", path, ("token", "exterior_node_tokens"))
    }

    def ring(tokens: Sequence[str], polygon_token: str) -> np.ndarray:
        """The [k, 2] corners the node tokens name, in order."""
        try:
            rows = [node_row[token] for token in tokens]
        except KeyError:
            token = next(t for t in tokens if t not in node_row)
            raise DataError(
                f"{path}: polygon {polygon_token!r} names node {token!r}, which does not exist"
            ) from None
        return coordinates[rows]

    shapes = []
    for area in _records(data, "drivable_area", path, ("token", "polygon_tokens")):
        for polygon_token in area["polygon_tokens"]:
            record = polygons.get(polygon_token)
            if record is None:
                raise DataError(
                    f"{path}: drivable_area {area['token']!r} names polygon {polygon_token!r}, which does not exist"
                )
            shell = ring(record["exterior_node_tokens"], polygon_token)
            holes = [ring(h, polygon_token) for h in _holes(record, path)]
            holes = [h for h in holes if len(h) >= 3]
            if len(shell) < 3:
                raise DataError(
                    f"{path}: polygon {polygon_token!r} has fewer than 3 exterior nodes"
                )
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
    every = np.concatenate([lane.points for lane in lanes]) if lanes else np.zeros((0, 2))
    if not (np.isfinite(every).all() and np.abs(every).max(initial=0.0) <= COORDINATE_LIMIT):
        for lane in lanes:  # one check of all points passed or not: name the first bad lane
            if not np.all(np.isfinite(lane.points)):
                raise DataError(f"{path}: lane {lane.token!r} discretises to non-finite points")
            check_coordinates(lane.points, f"{path}: lane {lane.token!r}")
    return LocationMap(
        location=location, path=path, lanes=lanes, drivable_area=build_drivable_area(data, path)
    )
