"""Names: versions, tables, files, locations, the nuScenes vocabulary, and scene names.

The v1.0 table names and the category / attribute / visibility / sensor records the
generator writes; the file names beside the devkit's (``SYNTHETIC.json`` is
:data:`trajbench.core.sources.SYNTHETIC_MARKER`); the four map locations; and which official
scene names ``--scenes N`` takes (:func:`scene_priority`) and which prediction split each
is in (:func:`prediction_split_scenes`), both read from the scene-splits file through
:mod:`trajbench.core.splits` (its one parser).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from trajbench.core.errors import ConfigError
from trajbench.core.sources import SYNTHETIC_MARKER
from trajbench.core.splits import nuscenes_scene_splits, read_scene_splits

VERSIONS = ("v1.0-trainval", "v1.0-mini")
TABLE_NAMES = (
    "attribute",
    "calibrated_sensor",
    "category",
    "ego_pose",
    "instance",
    "log",
    "map",
    "sample",
    "sample_annotation",
    "sample_data",
    "scene",
    "sensor",
    "visibility",
)
PREDICTION_FILE = Path("maps") / "prediction" / "prediction_scenes.json"
MARKER_FILE = SYNTHETIC_MARKER  # read by trajbench.converters.nuscenes.data_source_of
STATS_FILE = "SYNTHETIC_STATS.json"  # what was generated, next to real trainval's figures
FUTURE_STEPS = 12
PAST_STEPS = 4
# devkit: prediction train_val = the first NUM_IN_TRAIN_VAL scenes of official train,
# read from the scene-splits file by trajbench.core.splits (its one parser)
NUM_IN_TRAIN_VAL = read_scene_splits().num_in_train_val

# name -> (canvas width m, canvas height m, drives on the left)
LOCATIONS: dict[str, tuple[float, float, bool]] = {
    "boston-seaport": (2979.5, 2118.1, False),
    "singapore-onenorth": (1585.6, 2025.0, True),
    "singapore-queenstown": (3228.6, 3687.1, True),
    "singapore-hollandvillage": (2808.3, 2922.9, True),
}
# Location of the scene at place p of the priority list: LOCATION_CYCLE[p % 10]
# (Boston about half the scenes, as in nuScenes).
LOCATION_CYCLE = (
    "boston-seaport",
    "singapore-onenorth",
    "boston-seaport",
    "singapore-queenstown",
    "boston-seaport",
    "singapore-hollandvillage",
    "boston-seaport",
    "singapore-onenorth",
    "boston-seaport",
    "singapore-queenstown",
)
MINI_PRIORITY = (
    "scene-0061",
    "scene-0103",
    "scene-0655",
    "scene-0553",
    "scene-0916",
    "scene-0757",
    "scene-0796",
    "scene-1077",
    "scene-1094",
    "scene-1100",
)

CATEGORIES = (
    ("human.pedestrian.adult", "Adult subcategory."),
    ("human.pedestrian.child", "Child subcategory."),
    ("human.pedestrian.wheelchair", "Wheelchairs."),
    ("human.pedestrian.stroller", "Strollers."),
    ("human.pedestrian.personal_mobility", "Small electric or self-propelled vehicles."),
    ("human.pedestrian.police_officer", "Police officer."),
    ("human.pedestrian.construction_worker", "Construction worker"),
    ("animal", "All animals."),
    ("vehicle.car", "Vehicle designed primarily for personal use."),
    ("vehicle.motorcycle", "Gasoline or electric powered 2-wheeled vehicle."),
    ("vehicle.bicycle", "Human or electric powered 2-wheeled vehicle."),
    ("vehicle.bus.bendy", "Bendy bus subcategory."),
    ("vehicle.bus.rigid", "Rigid bus subcategory."),
    ("vehicle.truck", "Vehicles primarily designed to haul cargo."),
    ("vehicle.construction", "Vehicles primarily designed for construction."),
    ("vehicle.emergency.ambulance", "All types of ambulances."),
    ("vehicle.emergency.police", "All types of police vehicles."),
    ("vehicle.trailer", "Any vehicle trailer."),
    ("movable_object.barrier", "Temporary road barrier placed in the scene."),
    ("movable_object.trafficcone", "All types of traffic cone."),
    ("movable_object.pushable_pullable", "Objects that a pedestrian may push or pull."),
    ("movable_object.debris", "Movable object that is left on the driveable surface."),
    ("static_object.bicycle_rack", "Area or device intended to park or secure the bicycles."),
)
ATTRIBUTES = (
    ("vehicle.moving", "Vehicle is moving."),
    ("vehicle.stopped", "Vehicle, with a driver/rider in/on it, is currently stationary."),
    (
        "vehicle.parked",
        "Vehicle is stationary (usually for longer duration) with no immediate intent to move.",
    ),
    ("cycle.with_rider", "There is someone riding a bicycle or motorcycle."),
    ("cycle.without_rider", "There is NO rider on a bicycle or motorcycle."),
    ("pedestrian.sitting_lying_down", "The human is sitting or lying down."),
    ("pedestrian.standing", "The human is standing."),
    ("pedestrian.moving", "The human is moving."),
)
VISIBILITIES = (
    ("1", "v0-40", "visibility of whole object is between 0 and 40%"),
    ("2", "v40-60", "visibility of whole object is between 40 and 60%"),
    ("3", "v60-80", "visibility of whole object is between 60 and 80%"),
    ("4", "v80-100", "visibility of whole object is between 80 and 100%"),
)
SENSORS = (
    ("CAM_FRONT", "camera"),
    ("CAM_FRONT_RIGHT", "camera"),
    ("CAM_BACK_RIGHT", "camera"),
    ("CAM_BACK", "camera"),
    ("CAM_BACK_LEFT", "camera"),
    ("CAM_FRONT_LEFT", "camera"),
    ("LIDAR_TOP", "lidar"),
    ("RADAR_FRONT", "radar"),
    ("RADAR_FRONT_RIGHT", "radar"),
    ("RADAR_FRONT_LEFT", "radar"),
    ("RADAR_BACK_LEFT", "radar"),
    ("RADAR_BACK_RIGHT", "radar"),
)


def scene_priority(version: str) -> list[str]:
    """All scene names of ``version`` in the order ``--scenes N`` takes them (package doc)."""
    if version == "v1.0-mini":
        return list(MINI_PRIORITY)
    if version != "v1.0-trainval":
        raise ConfigError(f"unknown version {version!r}; use one of {list(VERSIONS)}")
    cut = nuscenes_scene_splits()
    pools = [list(cut["train_val"]), list(cut["train"]), list(cut["val"])]
    targets = [len(p) for p in pools]
    total_target = sum(targets)
    order = ["scene-0061", "scene-0103", "scene-0655"]
    counts = [0, 0, 0]
    for name in order:
        for i, pool in enumerate(pools):
            if name in pool:
                pool.remove(name)
                counts[i] += 1
                break
    while any(pools):
        n = sum(counts) + 1
        deficits = [
            targets[i] * n / total_target - counts[i] if pools[i] else -math.inf for i in range(3)
        ]
        best = int(np.argmax(deficits))
        order.append(pools[best].pop(0))
        counts[best] += 1
    return order


def prediction_split_scenes() -> dict[str, set[str]]:
    """The devkit's prediction split -> official scene names (train_val = train[:200])."""
    cut = nuscenes_scene_splits()
    return {
        name: set(cut[name]) for name in ("mini_train", "mini_val", "train", "train_val", "val")
    }
