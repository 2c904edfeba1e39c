"""AV2 scenario folders built with the ``av2`` package's own classes and serialisation.

Scenarios are ``av2.datasets.motion_forecasting.data_schema.ArgoverseScenario`` objects
written by ``serialize_argoverse_scenario_parquet``; map archives are JSON in the fields
``ArgoverseStaticMap.from_json`` reads (av2 has no map writer), loaded back by it.
Lanes include boundaries of different point counts with heights (av2 interpolates in
3-D) and a one-point boundary (av2's pivot case). Far points are part of every scenario
(where float32 would round by up to 4e-6 m): a fast scored track 40 m ahead of the focal
one at the current step whose future reaches about 125 m from the focal track, and a
lane 55-95 m ahead and 30 m to the side.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

av2_schema = pytest.importorskip("av2.datasets.motion_forecasting.data_schema")
serialization = pytest.importorskip("av2.datasets.motion_forecasting.scenario_serialization")

STEPS = 110


def _track(
    track_id: str,
    kind: str,
    category: int,
    steps: np.ndarray,
    start: np.ndarray,
    velocity: np.ndarray,
    rng: np.random.Generator,
    observed_until: int = 50,
) -> Any:
    states = []
    for t in steps.tolist():
        wobble = rng.normal(0.0, 0.05, 2)
        position = start + velocity * 0.1 * t + wobble
        states.append(
            av2_schema.ObjectState(
                observed=t < observed_until,
                timestep=int(t),
                position=(float(position[0]), float(position[1])),
                heading=float(np.arctan2(velocity[1], velocity[0]) + rng.normal(0.0, 0.02)),
                velocity=(float(velocity[0] + wobble[0]), float(velocity[1] - wobble[1])),
            )
        )
    return av2_schema.Track(
        track_id=track_id,
        object_states=states,
        object_type=av2_schema.ObjectType(kind),
        category=av2_schema.TrackCategory(category),
    )


def make_scenario(scenario_id: str, seed: int, test: bool = False, focal_steps: int = STEPS) -> Any:
    """A scenario near (2500, -1300) in the city frame: focal, two scored (one fast and
    far ahead), unscored with a gap, a fragment, a pedestrian and a static object;
    ``test`` keeps observed states only."""
    rng = np.random.default_rng(seed)
    last = 50 if test else STEPS
    base = np.array([2500.0, -1300.0]) + rng.uniform(-50, 50, 2)
    heading = rng.uniform(-np.pi, np.pi)
    direction = np.array([np.cos(heading), np.sin(heading)])
    normal = np.array([-direction[1], direction[0]])
    tracks = [
        _track(
            "focal", "vehicle", 3, np.arange(min(focal_steps, last)), base, 9.0 * direction, rng
        ),
        _track("17", "vehicle", 2, np.arange(last), base + 12 * direction, 7.0 * direction, rng),
        # 40 m ahead of the focal track at step 49, 84 m further at step 109
        _track(
            "far",
            "vehicle",
            2,
            np.arange(last),
            base + 15.4 * direction + 3.5 * normal,
            14.0 * direction,
            rng,
        ),
        _track(
            "23",
            "bus",
            1,
            np.concatenate([np.arange(0, 20), np.arange(30, last)]),
            base - 3.5 * normal,
            6.0 * direction,
            rng,
        ),
        _track(
            "31", "cyclist", 0, np.arange(35, min(80, last)), base + 5 * normal, 3 * direction, rng
        ),
        _track("ped", "pedestrian", 1, np.arange(last), base + 8 * normal, 1.2 * normal, rng),
        _track("cone", "static", 1, np.arange(last), base + 20 * direction, 0 * direction, rng),
    ]
    start_ns = 315_966_000_000_000_000 + seed * 1_000_000_000
    return av2_schema.ArgoverseScenario(
        scenario_id=scenario_id,
        timestamps_ns=np.linspace(start_ns, start_ns + 109 * 100_000_000, STEPS).astype(np.int64),
        tracks=tracks,
        focal_track_id="focal",
        city_name="pittsburgh",
        map_id=None,
        slice_id=None,
    )


def _points(xy: np.ndarray, z: np.ndarray) -> list[dict[str, float]]:
    return [{"x": float(a), "y": float(b), "z": float(c)} for (a, b), c in zip(xy, z, strict=True)]


def make_map(center: np.ndarray, heading: float, seed: int) -> dict[str, Any]:
    """Three chained lanes along the heading, a turning one, and a one-point-boundary lane."""
    rng = np.random.default_rng(seed)
    direction = np.array([np.cos(heading), np.sin(heading)])
    normal = np.array([-direction[1], direction[0]])
    lanes = {}

    def lane(
        lane_id: int, s0: float, s1: float, offset: float, left_n: int, right_n: int, **kw: Any
    ) -> None:
        def side(d: float, count: int) -> list[dict[str, float]]:
            s = np.sort(np.concatenate([[s0, s1], rng.uniform(s0, s1, count - 2)]))
            bend = 0.002 * (s - s0) ** 2 * kw.get("bend", 0.0)
            xy = center + np.outer(s, direction) + np.outer(offset + d + bend, normal)
            return _points(xy, rng.uniform(-0.3, 0.3, count) + 240.0)

        lanes[str(lane_id)] = {
            "id": lane_id,
            "lane_type": kw.get("lane_type", "VEHICLE"),
            "left_lane_boundary": side(1.8, left_n),
            "right_lane_boundary": side(-1.8, right_n),
            "left_lane_mark_type": "DASHED_WHITE",
            "right_lane_mark_type": "SOLID_WHITE",
            "left_neighbor_id": None,
            "right_neighbor_id": None,
            "predecessors": kw.get("pred", []),
            "successors": kw.get("succ", []),
            "is_intersection": kw.get("intersection", False),
        }

    lane(101, -30.0, 0.0, 0.0, 5, 8, succ=[102])
    lane(102, 0.0, 35.0, 0.0, 9, 4, pred=[101], succ=[103, 104])
    lane(103, 35.0, 70.0, 0.0, 3, 3, pred=[102])
    lane(104, 35.0, 60.0, 0.0, 6, 7, pred=[102], intersection=True, bend=1.0)
    lane(105, -10.0, 40.0, -3.6, 4, 4, lane_type="BUS")
    lane(107, 55.0, 95.0, 30.0, 7, 5)  # far ahead and to the side: 60-100 m away
    # a cul-de-sac: the left boundary is one point
    tip = center + 50.0 * direction + 3.6 * normal
    right = center + np.outer(np.linspace(20.0, 45.0, 6), direction) + 5.4 * normal
    lanes["106"] = {
        **lanes["105"],
        "id": 106,
        "lane_type": "BIKE",
        "left_lane_boundary": _points(tip[None], np.array([240.0])),
        "right_lane_boundary": _points(right, np.full(6, 240.1)),
    }
    ring = center + np.array([[-40, -8], [80, -8], [80, 8], [-40, 8]]) @ np.stack(
        [direction, normal]
    )
    return {
        "drivable_areas": {"7": {"id": 7, "area_boundary": _points(ring, np.zeros(4))}},
        "lane_segments": lanes,
        "pedestrian_crossings": {},
    }


def write_scenario(split_folder: Path, scenario: Any, seed: int) -> Path:
    """``<split_folder>/<id>/scenario_<id>.parquet`` (av2's serialiser) and its map archive."""
    folder = split_folder / scenario.scenario_id
    folder.mkdir(parents=True, exist_ok=True)
    serialization.serialize_argoverse_scenario_parquet(
        folder / f"scenario_{scenario.scenario_id}.parquet", scenario
    )
    focal = next((t for t in scenario.tracks if t.track_id == "focal"), scenario.tracks[0])
    state = focal.object_states[min(49, len(focal.object_states) - 1)]
    archive = make_map(np.asarray(state.position), float(state.heading), seed)
    (folder / f"log_map_archive_{scenario.scenario_id}.json").write_text(json.dumps(archive))
    return folder


def write_dataset(root: Path, train: int = 2, val: int = 1, test: int = 1) -> Path:
    """``root/{train,val,test}/`` with av2-serialised scenarios."""
    for split, count, offset in (("train", train, 0), ("val", val, 100), ("test", test, 200)):
        for i in range(count):
            scenario_id = f"{offset + i:08d}-0000-4000-8000-{seed_hex(offset + i)}"
            write_scenario(
                root / split,
                make_scenario(scenario_id, offset + i, test=split == "test"),
                offset + i,
            )
    return root


def seed_hex(seed: int) -> str:
    return f"{seed:012x}"
