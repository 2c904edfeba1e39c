"""nuScenes dataroot -> ScenarioNet pickles, the way ScenarioNet's nuScenes converter writes them.

Used to check that the ScenarioNet converter and the nuScenes converter agree on the
same scene (``tests/test_scenarionet_export.py``), and to turn a nuScenes-format
dataroot (e.g. ``trajbench synth``) into a ScenarioNet folder. The layout follows the
older ScenarioNet nuScenes converter, which made the real files in
``shared/data/scenarionet-nuscenes-mini``:

- one scenario per scene, ``sd_nuscenes_<version>_<scene>.pkl``, plus
  ``dataset_summary.pkl`` (file -> metadata) and ``dataset_mapping.pkl`` (file -> "");
- tracks at 10 Hz, ScenarioNet's interpolation of the 2 Hz keyframes: keyframe ``k`` is
  step ``5k``; between two consecutive keyframes where the instance is annotated,
  positions go linearly, ``p(5k + j) = p_k + (j / 5) (p_{k+1} - p_k)``, and headings
  likewise along the wrapped difference; an instance annotated at keyframe ``k`` but not
  at ``k - 1`` is valid from step ``5k`` on, one not annotated at ``k + 1`` is valid
  until step ``5k``. Velocity = the forward difference / 0.1 s (0 next to invalid steps);
- categories as ScenarioNet maps them: ``vehicle.bicycle`` / ``vehicle.motorcycle`` ->
  CYCLIST, other ``vehicle.*`` -> VEHICLE, ``human.pedestrian.*`` -> PEDESTRIAN,
  traffic cones and barriers -> TRAFFIC_CONE / TRAFFIC_BARRIER, every other category is
  left out (ScenarioNet drops what it cannot map);
- lanes: ``LANE_SURFACE_STREET`` with ``polyline`` = the devkit's lane discretisation at
  1 m (x, y, yaw; poses from :func:`trajbench.converters.nuscenes_map.discretize_lane_poses`) and
  ``polygon`` = the lane polygon; lane connectors are ``LANE_SURFACE_STREET`` without a
  polygon; no connectivity; only lanes with a centreline point within ``map_radius``
  (500 m, ScenarioNet's default) of the scene centre (the mean annotated position);
- the drivable area's outline as closed ``boundary_<i>`` lines
  (``ROAD_LINE_SOLID_SINGLE_WHITE``): every exterior and interior ring of the union of
  the location's ``drivable_area`` polygons.

Differences from ScenarioNet's own files: no ego track (``sdc_id`` absent), since a
dataroot written without sensor data has no ego poses and the prediction task does not
use it; ``z``, box sizes and lane / road dividers are not written (trajbench reads none
of them); ``metadata`` also carries ``nuscenes_sample_tokens`` and
``nuscenes_sample_timestamps`` (one per keyframe), so the converted samples keep the
nuScenes sample ids and times, and ``synthetic`` (True for a `trajbench synth` dataroot,
which the manifest's ``data_source`` then reports).
"""

from __future__ import annotations

import pickle
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from trajbench import schema
from trajbench.converters.geometry import wrap_angle
from trajbench.converters.nuscenes import NuScenesTables, read_tables
from trajbench.converters.nuscenes_map import (
    build_drivable_area,
    discretize_lane_poses,
    load_map_json,
    map_path,
)
from trajbench.converters.scenarionet.drivable import OUTLINE_PREFIX
from trajbench.converters.scenarionet.scenario import STEP_SECONDS, STEPS_PER_KEYFRAME
from trajbench.core.errors import DataError
from trajbench.core.sources import SYNTHETIC_MARKER

SCENARIONET_RESOLUTION = 1.0  # ScenarioNet's points_distance for lane centrelines
DEFAULT_MAP_RADIUS = 500.0


def scenarionet_type(category: str) -> str | None:
    """ScenarioNet's object type of a nuScenes category (None: left out)."""
    if category in ("vehicle.bicycle", "vehicle.motorcycle"):
        return "CYCLIST"
    if category.startswith("vehicle."):
        return "VEHICLE"
    if category.startswith("human.pedestrian."):
        return "PEDESTRIAN"
    if category == "movable_object.trafficcone":
        return "TRAFFIC_CONE"
    if category == "movable_object.barrier":
        return "TRAFFIC_BARRIER"
    return None


def interpolate_keyframes(
    values: np.ndarray, valid: np.ndarray, angular: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """ScenarioNet's 2 Hz -> 10 Hz interpolation (module docstring) of [K, ...] values.

    Returns (values [T, ...], valid [T]) with ``T = 5 (K - 1) + 1``; invalid steps hold 0.
    """
    values = np.asarray(values, dtype=np.float64)
    k_count = len(valid)
    steps = STEPS_PER_KEYFRAME * (k_count - 1) + 1
    out = np.zeros((steps, *values.shape[1:]))
    new_valid = np.zeros(steps, dtype=bool)
    fraction = np.arange(STEPS_PER_KEYFRAME) / STEPS_PER_KEYFRAME
    for k in range(k_count):
        if not valid[k]:
            continue
        s = STEPS_PER_KEYFRAME * k
        new_valid[s] = True
        out[s] = values[k]
        if k + 1 < k_count and valid[k + 1]:
            delta = values[k + 1] - values[k]
            if angular:
                delta = wrap_angle(delta)
            shape = (STEPS_PER_KEYFRAME,) + (1,) * (values.ndim - 1)
            out[s : s + STEPS_PER_KEYFRAME] = values[k] + fraction.reshape(shape) * delta
            new_valid[s : s + STEPS_PER_KEYFRAME + 1] = True
    if angular:
        out = np.where(new_valid, wrap_angle(out), 0.0)
    return out, new_valid


def _velocity(position: np.ndarray, valid: np.ndarray) -> np.ndarray:
    velocity = np.zeros_like(position)
    velocity[:-1] = np.diff(position, axis=0) / STEP_SECONDS
    both = valid[:-1] & valid[1:]
    velocity[:-1][~both] = 0.0
    velocity[-1] = 0.0
    return velocity


def _polygon_xy(
    data: dict[str, Any], nodes: dict[str, tuple[float, float]], token: str, path: Path
) -> np.ndarray:
    record = data["_polygons"].get(token)
    if record is None:
        raise DataError(f"{path}: lane polygon {token!r} does not exist")
    try:
        return np.array([nodes[t] for t in record["exterior_node_tokens"]], dtype=np.float64)
    except KeyError as error:
        raise DataError(
            f"{path}: polygon {token!r} names node {error.args[0]!r}, which does not exist"
        ) from None


def location_map_features(
    dataroot: Path, location: str
) -> tuple[dict[str, dict[str, Any]], dict[str, np.ndarray]]:
    """All lanes / connectors (features) of a location and their centreline points, plus outline rings."""
    path = map_path(dataroot, location)
    data = load_map_json(path)
    nodes = {n["token"]: (float(n["x"]), float(n["y"])) for n in data["node"]}
    data["_polygons"] = {p["token"]: p for p in data["polygon"]}
    features: dict[str, dict[str, Any]] = {}
    centres: dict[str, np.ndarray] = {}
    for layer, connector in (("lane", False), ("lane_connector", True)):
        for record in data[layer]:
            token = record["token"]
            poses = discretize_lane_poses(
                data["arcline_path_3"].get(token, []), SCENARIONET_RESOLUTION
            )
            if len(poses) == 0:
                continue
            feature: dict[str, Any] = {"type": "LANE_SURFACE_STREET", "polyline": poses}
            if not connector:
                feature["polygon"] = _polygon_xy(data, nodes, record["polygon_token"], path)
            features[token] = feature
            centres[token] = poses[:, :2]
    area = build_drivable_area(data, path)
    rings = []
    for polygon in shapely.get_parts(area):
        if isinstance(polygon, shapely.Polygon) and not polygon.is_empty:
            rings.append(np.asarray(polygon.exterior.coords))
            rings.extend(np.asarray(hole.coords) for hole in polygon.interiors)
    for i, ring in enumerate(rings):
        features[f"{OUTLINE_PREFIX}{i}"] = {
            "type": "ROAD_LINE_SOLID_SINGLE_WHITE",
            "polyline": ring[:, :2],
        }
    return features, centres


def scene_scenario(
    tables: NuScenesTables,
    scene: int,
    version: str,
    features: dict[str, dict[str, Any]],
    centres: dict[str, np.ndarray],
    map_radius: float | None,
    synthetic: bool = False,
) -> dict[str, Any]:
    """One scene as a ScenarioNet scenario dict."""
    name = tables.scene_name[scene]
    samples = np.flatnonzero(tables.sample_scene == scene)
    samples = samples[np.argsort(tables.sample_time[samples], kind="stable")]
    keyframe_of = {int(s): k for k, s in enumerate(samples)}
    k_count = len(samples)
    length = STEPS_PER_KEYFRAME * (k_count - 1) + 1
    anns = np.flatnonzero(np.isin(tables.ann_sample, samples))
    tracks: dict[str, Any] = {}
    for instance in np.unique(tables.ann_instance[anns]).tolist():
        kind = scenarionet_type(tables.instance_category[instance])
        if kind is None:
            continue
        mine = anns[tables.ann_instance[anns] == instance]
        frames = np.array([keyframe_of[int(s)] for s in tables.ann_sample[mine]])
        valid = np.zeros(k_count, dtype=bool)
        valid[frames] = True
        xy = np.zeros((k_count, 2))
        yaw = np.zeros(k_count)
        xy[frames], yaw[frames] = tables.ann_xy[mine], tables.ann_yaw[mine]
        position2, step_valid = interpolate_keyframes(xy, valid)
        heading, _ = interpolate_keyframes(yaw, valid, angular=True)
        position = np.zeros((length, 3))
        position[:, :2] = np.where(step_valid[:, None], position2, 0.0)
        token = tables.instance_token[instance]
        tracks[token] = {
            "type": kind,
            "state": {
                "position": position,
                "heading": heading,
                "velocity": _velocity(position[:, :2], step_valid),
                "valid": step_valid.astype(np.float64),
                "length": np.zeros((length, 1)),
                "width": np.zeros((length, 1)),
                "height": np.zeros((length, 1)),
            },
            "metadata": {
                "track_length": length,
                "type": tables.instance_category[instance],
                "object_id": token,
                "original_id": token,
            },
        }
    scene_features = features
    if map_radius is not None and len(anns):
        centre = tables.ann_xy[anns].mean(axis=0)
        scene_features = {
            token: feature
            for token, feature in features.items()
            if token not in centres
            or np.min(np.linalg.norm(centres[token] - centre, axis=1)) <= map_radius
        }
    metadata = {
        "dataset": "nuscenes",
        "metadrive_processed": False,
        "map": tables.scene_location[scene],
        "coordinate": "right-handed",
        "scenario_token": tables.scene_token[scene],
        "id": name,
        "scenario_id": name,
        "sample_rate": STEP_SECONDS,
        "ts": np.arange(length) * STEP_SECONDS,
        "nuscenes_sample_tokens": [tables.sample_token[int(s)] for s in samples],
        "nuscenes_sample_timestamps": [int(tables.sample_time[int(s)]) for s in samples],
        "synthetic": synthetic,
    }
    return {
        "id": name,
        "version": "nuscenes" + version,
        "length": length,
        "metadata": metadata,
        "tracks": tracks,
        "dynamic_map_states": {},
        "map_features": scene_features,
    }


def nuscenes_dataroot_to_scenarionet(
    dataroot: Path,
    version: str,
    out_dir: Path,
    scenes: Sequence[str] | None = None,
    map_radius: float | None = DEFAULT_MAP_RADIUS,
) -> list[Path]:
    """Write one ScenarioNet pickle per scene of ``DATAROOT/<version>`` (all, or ``scenes``).

    Returns the scenario files; ``dataset_summary.pkl`` and ``dataset_mapping.pkl`` are
    written beside them. Every file is written atomically.
    """
    dataroot, out_dir = Path(dataroot), Path(out_dir)
    tables = read_tables(dataroot, version)
    synthetic = (dataroot / SYNTHETIC_MARKER).is_file()
    wanted = list(scenes) if scenes is not None else sorted(tables.scene_name)
    missing = [s for s in wanted if s not in tables.scene_index]
    if missing:
        raise DataError(f"{tables.table('scene')}: no scene(s) {missing}")
    maps: dict[str, tuple[dict[str, dict[str, Any]], dict[str, np.ndarray]]] = {}
    summary: dict[str, Any] = {}
    paths = []
    for name in wanted:
        scene = tables.scene_index[name]
        location = tables.scene_location[scene]
        if location not in maps:
            maps[location] = location_map_features(dataroot, location)
        scenario = scene_scenario(
            tables, scene, version, *maps[location], map_radius=map_radius, synthetic=synthetic
        )
        file_name = f"sd_nuscenes_{version}_{name}.pkl"
        path = out_dir / file_name
        schema.atomic_write_bytes(path, pickle.dumps(scenario, protocol=4))
        summary[file_name] = {k: v for k, v in scenario["metadata"].items() if k != "ts"}
        paths.append(path)
    schema.atomic_write_bytes(out_dir / "dataset_summary.pkl", pickle.dumps(summary, protocol=4))
    schema.atomic_write_bytes(
        out_dir / "dataset_mapping.pkl", pickle.dumps({name: "" for name in summary}, protocol=4)
    )
    return paths
