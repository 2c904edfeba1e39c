"""Options and densities: :class:`SynthConfig`, the ``light`` / ``realistic`` presets.

:class:`SynthConfig` holds one dataroot's options (its defaults are the ``light``
density); :func:`density_config` applies a named preset. Also here: the vehicle types
and the realistic category mixes and sizes the traffic draws from, the real
v1.0-trainval figures a dataroot is compared with (:data:`REAL_TRAINVAL`), and
:class:`SynthSummary`, what a written dataroot holds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trajbench.converters.synthetic.names import LOCATIONS, VERSIONS, scene_priority
from trajbench.core.errors import ConfigError

# category -> (share among moving road vehicles, width range, length range, height range,
#              cruise speed range m/s)
VEHICLE_TYPES: dict[
    str,
    tuple[
        float, tuple[float, float], tuple[float, float], tuple[float, float], tuple[float, float]
    ],
] = {
    "vehicle.car": (0.80, (1.75, 2.05), (4.2, 5.0), (1.45, 1.9), (12.0, 20.0)),
    "vehicle.truck": (0.08, (2.3, 2.6), (6.5, 10.0), (2.8, 3.6), (7.0, 13.0)),
    "vehicle.bus.rigid": (0.05, (2.8, 3.0), (10.5, 12.5), (3.2, 3.6), (7.0, 12.0)),
    "vehicle.motorcycle": (0.04, (0.75, 0.9), (2.0, 2.3), (1.4, 1.6), (9.0, 17.0)),
    "vehicle.construction": (0.015, (2.5, 2.9), (6.0, 8.0), (3.0, 3.5), (5.0, 10.0)),
    "vehicle.emergency.police": (0.015, (1.85, 2.0), (4.8, 5.2), (1.5, 1.8), (9.0, 17.0)),
}


# Real nuScenes v1.0-trainval, for comparison with what a dataroot holds (see
# SYNTHETIC_STATS.json). Keyframes and boxes from the nuScenes paper and devkit
# documentation (1.4 M boxes over 40k keyframes, about 35 a keyframe); category shares
# are the published per-category annotation counts of trainval (nuscenes.org, data
# annotation statistics), approximate, rounded to 0.01; mean track length = annotations / instances
# (about 1.17 M / 64k). Lanes and connectors: "thousands each" per map;
# the real per-km2 figures are not in the reference, so none are claimed here.
REAL_TRAINVAL: dict[str, Any] = {
    "annotations_per_keyframe": 35.0,
    "mean_track_length_keyframes": 18.1,
    # prediction train + train_val + val entries (32,186 + 8,560 + 9,041, reference.md)
    # over trainval's 34,149 keyframes
    "prediction_entries": 32186 + 8560 + 9041,
    "prediction_entries_per_keyframe": (32186 + 8560 + 9041) / 34149,
    "category_group_shares": {
        "vehicle.car": 0.42,
        "other vehicles (truck, bus, trailer, construction, motorcycle, emergency)": 0.13,
        "vehicle.bicycle": 0.01,
        "human.pedestrian.*": 0.19,
        "movable_object.* / static_object.*": 0.25,
    },
    "map_canvas_m": {loc: [w, h] for loc, (w, h, _) in LOCATIONS.items()},
    "mini_annotations_per_keyframe": 18538 / 404,
    "mini_mean_track_length_keyframes": 18538 / 911,
}

# Densities of `trajbench synth --density`: light = small and fast (tests, demos);
# realistic = real trainval's annotations per keyframe, category mix and prediction
# entries per keyframe (most cars parked: on the shoulders and in a car park) on
# city-sized maps that cover the real canvases (a denser, bigger road network, see
# build_map).
DENSITIES = ("light", "realistic")
_REALISTIC_OPTIONS: dict[str, Any] = {
    "vehicles_per_lane": 0.7,
    "pedestrians": (10, 22),
    "parked": (40, 80),
    "carpark_cars": (10, 45),
    "cyclists": (1, 3),
    "static_objects": (47, 94),
    "lane_change_probability": 0.15,
    "city_map": True,
}
# realistic density: moving-vehicle, parked-vehicle, pedestrian and static-object mixes
# (category, share); sizes (width, length, height ranges) of those not in VEHICLE_TYPES
REALISTIC_MOVING_SHARES = (
    ("vehicle.car", 0.66),
    ("vehicle.truck", 0.2),
    ("vehicle.bus.rigid", 0.05),
    ("vehicle.motorcycle", 0.04),
    ("vehicle.construction", 0.04),
    ("vehicle.emergency.police", 0.01),
)
REALISTIC_PARKED_SHARES = (
    ("vehicle.car", 0.70),
    ("vehicle.truck", 0.14),
    ("vehicle.trailer", 0.10),
    ("vehicle.construction", 0.06),
)
REALISTIC_PEDESTRIAN_SHARES = (
    ("human.pedestrian.adult", 0.94),
    ("human.pedestrian.construction_worker", 0.04),
    ("human.pedestrian.child", 0.01),
    ("human.pedestrian.stroller", 0.01),
)
# static object category -> (share, (width, length, height), mid-sidewalk (else at the curb))
STATIC_OBJECTS: dict[str, tuple[float, tuple[float, float, float], bool]] = {
    "movable_object.barrier": (0.51, (0.5, 2.3, 1.0), False),
    "movable_object.trafficcone": (0.33, (0.4, 0.4, 1.0), False),
    "movable_object.pushable_pullable": (0.08, (0.6, 0.7, 1.1), True),
    "static_object.bicycle_rack": (0.07, (0.6, 3.0, 1.0), True),
    "movable_object.debris": (0.01, (0.5, 0.5, 0.3), False),
}
EXTRA_SIZES: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "vehicle.trailer": ((2.4, 2.6), (8.0, 12.0), (3.2, 3.8)),
    "vehicle.bicycle": ((0.55, 0.7), (1.6, 1.9), (1.2, 1.4)),
}


def _pick(rng: np.random.Generator, shares: tuple[tuple[str, float], ...]) -> str:
    """A category drawn with probability share / sum(shares)."""
    weights = np.array([w for _, w in shares])
    return shares[int(rng.choice(len(shares), p=weights / weights.sum()))][0]


@dataclass(frozen=True)
class SynthConfig:
    """Options of one synthetic dataroot. Defaults give the ``light`` density.

    ``density`` names the preset the counts came from (:func:`density_config`);
    ``static_objects`` is the range of barriers, cones and other static objects per
    scene; ``carpark_cars`` the range of cars parked in rows in a lot beside one street; ``city_map`` builds maps whose grid of intersections covers the whole
    canvas (``grid`` is then unused); ``location`` puts every scene at that one location
    (default: about half Boston, the rest the three Singapore maps, as in nuScenes).

    ``vehicles_per_lane`` is the mean of the Poisson number of vehicles spawned on each
    approach lane of the watched intersection; ``stationary_threshold_m`` is the
    displacement below which a vehicle entry is left out of the prediction split.

    Keyframe timing (:mod:`~trajbench.converters.synthetic.keyframes`): ``jitter_ms``
    bounds each keyframe's sub-sweep offset from the 2 Hz grid; ``sweep_shift_share`` is
    the share of keyframes a whole lidar sweep (50 ms) early or late, in runs of
    ``sweep_shift_run`` keyframes on average.
    """

    scenes: int = 6
    seed: int = 0
    version: str = "v1.0-trainval"
    keyframes_min: int = 39
    keyframes_max: int = 41
    jitter_ms: float = 0.5
    sweep_shift_share: float = 0.1
    sweep_shift_run: float = 2.25
    vehicles_per_lane: float = 0.65
    pedestrians: tuple[int, int] = (5, 14)
    parked: tuple[int, int] = (8, 20)
    cyclists: tuple[int, int] = (0, 2)
    lane_change_probability: float = 0.2
    stationary_threshold_m: float = 1.0
    grid: int = 5
    density: str = "light"
    static_objects: tuple[int, int] = (0, 0)
    carpark_cars: tuple[int, int] = (0, 0)
    city_map: bool = False
    location: str | None = None
    overwrite: bool = False

    def validate(self) -> None:
        """Raise ConfigError for an option the generator cannot honour."""
        if self.version not in VERSIONS:
            raise ConfigError(f"unknown version {self.version!r}; use one of {list(VERSIONS)}")
        if self.scenes < 1:
            raise ConfigError(f"--scenes must be at least 1 (got {self.scenes})")
        limit = len(scene_priority(self.version))
        if self.scenes > limit:
            raise ConfigError(
                f"--scenes {self.scenes} is more than the {limit} official scene names of {self.version}"
            )
        if not 13 <= self.keyframes_min <= self.keyframes_max <= 60:
            raise ConfigError(
                f"keyframes must satisfy 13 <= min <= max <= 60 (got {self.keyframes_min}, {self.keyframes_max})"
            )
        if not 0.0 <= self.jitter_ms <= 24.0:
            raise ConfigError(
                "jitter_ms must be in [0, 24] so 12 steps, their ends a sweep off each way, "
                f"stay within 6.15 s (got {self.jitter_ms})"
            )
        if not 0.0 <= self.sweep_shift_share < 0.5 or self.sweep_shift_run < 1.0:
            raise ConfigError(
                "sweep_shift_share must be in [0, 0.5) and sweep_shift_run at least 1 "
                f"(got {self.sweep_shift_share}, {self.sweep_shift_run})"
            )
        if not 2 <= self.grid <= 5:  # 5 x 5 is what fits the smallest canvas (singapore-onenorth)
            raise ConfigError(f"grid must be 2 to 5 intersections a side (got {self.grid})")
        if self.density not in DENSITIES:
            raise ConfigError(f"unknown density {self.density!r}; use one of {list(DENSITIES)}")
        if self.location is not None and self.location not in LOCATIONS:
            raise ConfigError(f"unknown location {self.location!r}; use one of {list(LOCATIONS)}")


def density_config(density: str, **options: Any) -> SynthConfig:
    """SynthConfig of a named density (``light`` or ``realistic``), other options as given.

    ``realistic`` sets the agent counts that give about 35 annotations per keyframe in
    real trainval's category mix (see REAL_TRAINVAL) and ``city_map``.
    """
    if density not in DENSITIES:
        raise ConfigError(f"unknown density {density!r}; use one of {list(DENSITIES)}")
    preset = dict(_REALISTIC_OPTIONS) if density == "realistic" else {}
    preset.update(options)
    return SynthConfig(density=density, **preset)


@dataclass
class SynthSummary:
    """What :func:`write_dataroot` wrote (also stored as ``SYNTHETIC.json``)."""

    dataroot: str
    version: str
    seed: int
    scenes: int
    samples: int
    annotations: int
    instances: int
    locations: list[str]
    prediction_entries: dict[str, int]
    generator: str = "trajbench synth"
    config: dict[str, Any] = field(default_factory=dict)
