"""The agents beside the road of one scene: parked cars, a car park, pedestrians, static objects.

:func:`roadside_candidates` places them around intersection ``xi`` (see the package
docstring of :mod:`trajbench.converters.synthetic`), as candidates in the order
:func:`~trajbench.converters.synthetic.scene.simulate_scene` keeps them: parked cars on the
shoulders, cars in rows in a car park, pedestrians on the sidewalks and crossings,
barriers, cones and racks.
"""

from __future__ import annotations

import math

import numpy as np

from trajbench.converters.synthetic.config import (
    EXTRA_SIZES,
    REALISTIC_PARKED_SHARES,
    REALISTIC_PEDESTRIAN_SHARES,
    STATIC_OBJECTS,
    VEHICLE_TYPES,
    SynthConfig,
    _pick,
)
from trajbench.converters.synthetic.network import SHOULDER, SIDEWALK, SynthMap
from trajbench.converters.synthetic.traffic import (
    Candidate,
    _choose,
    _pedestrian_path,
    _road_pose,
    _standing,
)


def roadside_candidates(
    smap: SynthMap, xi: int, rng: np.random.Generator, config: SynthConfig, times: np.ndarray
) -> list[Candidate]:
    """Standing and walking candidates around intersection ``xi`` at keyframe ``times`` (s)."""
    x = smap.intersections[xi]
    side = smap.traffic_side
    realistic = config.density == "realistic"
    n_kf = len(times)
    candidates: list[Candidate] = []
    # ---- parked vehicles on the shoulders of the intersection's streets ----------------
    always = np.ones(n_kf, dtype=bool)
    for _ in range(int(rng.integers(config.parked[0], config.parked[1] + 1))):
        arm = _choose(rng, sorted(x.arms))
        road = smap.roads[x.arms[arm]]
        along = float(rng.uniform(10, 90))
        if road.length < along + 10:
            continue
        if realistic:
            category = _pick(rng, REALISTIC_PARKED_SHARES)
        else:
            category = "vehicle.car" if rng.random() < 0.92 else "vehicle.truck"
        if category in EXTRA_SIZES:
            wr, lr, hr = EXTRA_SIZES[category]
        else:
            _, wr, lr, hr, _ = VEHICLE_TYPES[category]
        size = (float(rng.uniform(*wr)), float(rng.uniform(*lr)), float(rng.uniform(*hr)))
        sign = int(rng.choice([-1, 1]))
        # centre 0.2 m inside the curb, so the car stays 0.4+ m off the curbside lane
        eta = sign * (road.n_lanes * road.lane_width + SHOULDER - size[0] / 2 - 0.2)
        px, py, outward = _road_pose(smap, xi, arm, along, eta)
        heading = outward + (0.0 if sign == side else math.pi) + float(rng.normal(0, 0.03))
        candidates.append(
            _standing(
                category, size, (px, py), heading, always, float(rng.uniform(45, 70)), "parked"
            )
        )

    # ---- a car park beside one street: rows of cars, 2.8 m apart, nose to the street ----
    if config.carpark_cars[1] > 0:
        n_lot = int(rng.integers(config.carpark_cars[0], config.carpark_cars[1] + 1))
        arm = _choose(rng, sorted(x.arms))
        road = smap.roads[x.arms[arm]]
        sign = int(rng.choice([-1, 1]))
        lot_edge = road.n_lanes * road.lane_width + SHOULDER + SIDEWALK + 3.5
        first_d = float(rng.uniform(5, 20))
        per_row = max(1, int((min(road.length, 100.0) - first_d - 5) // 2.8))
        for c_i in range(n_lot):
            row_i, slot = divmod(c_i, per_row)
            if rng.random() < 0.2:  # an empty bay
                continue
            category = "vehicle.car" if rng.random() < 0.95 else "vehicle.truck"
            _, wr, lr, hr, _ = VEHICLE_TYPES[category]
            size = (float(rng.uniform(*wr)), float(rng.uniform(*lr)), float(rng.uniform(*hr)))
            eta = sign * (lot_edge + size[1] / 2 + row_i * 6.5)
            px, py, outward = _road_pose(smap, xi, arm, first_d + slot * 2.8, eta)
            heading = outward + sign * math.pi / 2 + float(rng.normal(0, 0.05))
            candidates.append(
                _standing(
                    category, size, (px, py), heading, always, float(rng.uniform(45, 70)), "parked"
                )
            )

    # ---- pedestrians ------------------------------------------------------------------
    for _ in range(int(rng.integers(config.pedestrians[0], config.pedestrians[1] + 1))):
        path = _pedestrian_path(smap, xi, rng)
        if realistic:
            category = _pick(rng, REALISTIC_PEDESTRIAN_SHARES)
        else:
            category = "human.pedestrian.adult" if rng.random() < 0.9 else "human.pedestrian.child"
        if not category.endswith("child"):
            size = (
                float(rng.uniform(0.55, 0.75)),
                float(rng.uniform(0.6, 0.85)),
                float(rng.uniform(1.6, 1.9)),
            )
        else:
            size = (0.5, 0.5, float(rng.uniform(1.0, 1.4)))
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        if rng.random() < 0.15:  # standing
            speed_p = np.zeros(n_kf)
            s_p = np.full(n_kf, float(rng.uniform(0, cum[-1])))
        else:
            pace = float(rng.uniform(0.9, 1.7))
            wait_at = float(rng.uniform(0, cum[-1]))
            wait = float(rng.uniform(0, 8)) if rng.random() < 0.4 else 0.0
            t0 = float(rng.uniform(-8, 10))
            walked = np.clip(times - t0, 0, None) * pace
            walked = np.where(walked > wait_at, np.maximum(wait_at, walked - wait * pace), walked)
            s_p = np.clip(walked, 0, cum[-1])
            speed_p = np.gradient(s_p, times)
        ped_x = np.interp(s_p, cum, path[:, 0])
        ped_y = np.interp(s_p, cum, path[:, 1])
        seg_yaw = np.arctan2(np.diff(path[:, 1]), np.diff(path[:, 0]))
        which = np.clip(np.searchsorted(cum, s_p, side="right") - 1, 0, len(seg_yaw) - 1)
        candidates.append(
            (
                category,
                size,
                np.stack([ped_x, ped_y], axis=1),
                seg_yaw[which],
                speed_p,
                always,
                float(rng.uniform(35, 55)),
                "pedestrian",
            )
        )

    # ---- static objects: barriers and cones on the shoulders, racks on the sidewalks ----
    if config.static_objects[1] > 0:
        static_shares = tuple((name, v[0]) for name, v in STATIC_OBJECTS.items())
        n_static = int(rng.integers(config.static_objects[0], config.static_objects[1] + 1))
        placed = 0
        while placed < n_static:
            category = _pick(rng, static_shares)
            _, size, on_sidewalk = STATIC_OBJECTS[category]
            arm = _choose(rng, sorted(x.arms))
            road = smap.roads[x.arms[arm]]
            first_d = float(rng.uniform(6, 90))
            sign = int(rng.choice([-1, 1]))
            curb_m = road.n_lanes * road.lane_width + SHOULDER
            # a row of 1-4 objects (barriers and cones come in rows), 1.2 x length apart
            in_row = int(rng.integers(1, 5)) if not on_sidewalk else 1
            for ri in range(min(in_row, n_static - placed)):
                placed += 1
                d = first_d + ri * 1.2 * max(size[1], size[0])
                if road.length < d + 5:
                    continue
                # shoulder objects just outside the curb (parked cars hold the shoulder)
                eta = sign * (curb_m + SIDEWALK / 2 if on_sidewalk else curb_m + size[0] / 2 + 0.15)
                px, py, outward = _road_pose(smap, xi, arm, d, eta)
                heading = outward + float(rng.normal(0, 0.05))
                candidates.append(
                    _standing(
                        category,
                        size,
                        (px, py),
                        heading,
                        always,
                        float(rng.uniform(35, 55)),
                        "static",
                    )
                )
    return candidates
