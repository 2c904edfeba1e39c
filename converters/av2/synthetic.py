"""A small synthetic dataset in AV2's layout and formats (``trajbench synth --format av2``).

``ROOT/{train,val,test}/<scenario_id>/scenario_<scenario_id>.parquet`` in the columns
and types av2's ``serialize_argoverse_scenario_parquet`` writes, and
``log_map_archive_<scenario_id>.json`` in the fields ``ArgoverseStaticMap.from_json``
reads (``tests/test_av2_synthetic.py`` loads both with av2). ``ROOT/SYNTHETIC.json``
marks it synthetic, so tables say so.

Each scenario: a two-lane road (an arc of curvature kappa, |kappa| <= 1/80 per m, 3.5 m
lanes, eight 25 m lane segments per lane, chained by predecessors / successors, the
lanes each other's neighbours) in city coordinates; the focal vehicle on one lane at
speed v_0 in [4, 14] m/s with a constant acceleration in [-0.6, 0.6] m/s^2 (speed kept
>= 0.5 m/s) over 11 s at 10 Hz, its heading the lane's tangent; two to five other
vehicles on either lane (scored, unscored, one fragment seen for part of the time), and
a pedestrian beside the road. ``test`` scenarios hold only the 50 observed steps, as
AV2's test split does.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from trajbench.core.io import atomic_path, atomic_write_json
from trajbench.core.sources import SYNTHETIC_MARKER

STEPS = 110
OBSERVED = 50
DT_S = 0.1
LANE_WIDTH_M = 3.5
SEGMENT_M = 25.0
SEGMENTS_PER_LANE = 8
CITY = "synthetic"


@dataclass(frozen=True)
class Av2SynthConfig:
    """How many scenarios per split and the seed."""

    train: int = 24
    val: int = 8
    test: int = 4
    seed: int = 0


def _road(rng: np.random.Generator) -> tuple[np.ndarray, float, float, np.ndarray]:
    """(start point, start heading, curvature, offset) of the road's centre line."""
    start = np.array([rng.uniform(-3000, 3000), rng.uniform(-3000, 3000)])
    return start, float(rng.uniform(-np.pi, np.pi)), float(rng.uniform(-1, 1) / 80.0), start


def _arc(start: np.ndarray, heading: float, kappa: float, s: np.ndarray, offset: float):
    """Points (and tangent headings) at arc length ``s`` of the arc, ``offset`` m to its left."""
    if abs(kappa) < 1e-9:
        phi = np.full_like(s, heading)
        x = start[0] + s * np.cos(heading)
        y = start[1] + s * np.sin(heading)
    else:
        phi = heading + kappa * s
        x = start[0] + (np.sin(phi) - np.sin(heading)) / kappa
        y = start[1] - (np.cos(phi) - np.cos(heading)) / kappa
    left = np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
    points = np.stack([x, y], axis=-1) + offset * left
    return points, phi


def _points(xy: np.ndarray, z: float = 0.0) -> list[dict[str, float]]:
    return [{"x": float(x), "y": float(y), "z": z} for x, y in xy]


def _map_json(start: np.ndarray, heading: float, kappa: float) -> dict:
    """Two lanes (centres at -1.75 m and +1.75 m), eight segments each, and the road."""
    lanes = {}
    for lane in range(2):
        centre = (lane - 0.5) * LANE_WIDTH_M
        for k in range(SEGMENTS_PER_LANE):
            lane_id = 1000 * (lane + 1) + k
            s = np.linspace(k * SEGMENT_M, (k + 1) * SEGMENT_M, 6)
            left, _ = _arc(start, heading, kappa, s, centre + LANE_WIDTH_M / 2)
            right, _ = _arc(start, heading, kappa, s, centre - LANE_WIDTH_M / 2)
            other = 1000 * (2 - lane) + k
            lanes[str(lane_id)] = {
                "id": lane_id,
                "lane_type": "VEHICLE",
                "left_lane_boundary": _points(left),
                "right_lane_boundary": _points(right),
                "left_lane_mark_type": "DASHED_WHITE" if lane == 0 else "SOLID_YELLOW",
                "right_lane_mark_type": "SOLID_WHITE" if lane == 0 else "DASHED_WHITE",
                "left_neighbor_id": other if lane == 0 else None,
                "right_neighbor_id": other if lane == 1 else None,
                "predecessors": [lane_id - 1] if k > 0 else [],
                "successors": [lane_id + 1] if k < SEGMENTS_PER_LANE - 1 else [],
                "is_intersection": False,
            }
    s = np.linspace(-10.0, SEGMENT_M * SEGMENTS_PER_LANE + 10.0, 24)
    left, _ = _arc(start, heading, kappa, s, LANE_WIDTH_M + 1.0)
    right, _ = _arc(start, heading, kappa, s, -LANE_WIDTH_M - 1.0)
    ring = np.concatenate([right, left[::-1]])
    return {
        "drivable_areas": {"1": {"id": 1, "area_boundary": _points(ring)}},
        "lane_segments": lanes,
        "pedestrian_crossings": {},
    }


def _motion(rng: np.random.Generator, s0: float) -> np.ndarray:
    """Arc length [110] of a vehicle with a random start speed and constant acceleration."""
    v0, accel = rng.uniform(4.0, 14.0), rng.uniform(-0.6, 0.6)
    speed = np.maximum(v0 + accel * DT_S * np.arange(STEPS), 0.5)
    return s0 + np.concatenate([[0.0], np.cumsum(speed[:-1] * DT_S)])


def _scenario_table(
    rng: np.random.Generator, scenario_id: str, test: bool
) -> tuple[pa.Table, dict]:
    start, heading, kappa, _ = _road(rng)
    tracks: list[dict] = []
    others = int(rng.integers(2, 6))
    for index in range(1 + others):
        lane = int(rng.integers(0, 2))
        s = _motion(rng, rng.uniform(5.0, 40.0) + (0 if index == 0 else rng.uniform(-5, 30)))
        xy, phi = _arc(start, heading, kappa, s, (lane - 0.5) * LANE_WIDTH_M)
        velocity = np.gradient(xy, DT_S, axis=0)
        steps = np.arange(STEPS)
        if index == 0:
            category, track_id = 3, "focal"
        elif index == others:
            category, track_id = 0, f"{index}"  # a fragment: seen for part of the time
            steps = steps[int(rng.integers(10, 40)) : int(rng.integers(60, 100))]
        else:
            category, track_id = int(rng.choice([1, 2])), f"{index}"
        tracks.append(
            dict(
                track_id=track_id,
                object_type="vehicle",
                category=category,
                steps=steps,
                xy=xy[steps],
                heading=phi[steps],
                velocity=velocity[steps],
            )
        )
    walk, _ = _arc(start, heading, kappa, np.full(STEPS, 30.0), LANE_WIDTH_M + 2.5)
    tracks.append(
        dict(
            track_id="ped",
            object_type="pedestrian",
            category=1,
            steps=np.arange(STEPS),
            xy=walk + np.outer(np.arange(STEPS) * DT_S * 0.8, [np.cos(heading), np.sin(heading)]),
            heading=np.full(STEPS, heading),
            velocity=np.tile([0.8 * np.cos(heading), 0.8 * np.sin(heading)], (STEPS, 1)),
        )
    )
    columns: dict[str, list] = {k: [] for k in _SCHEMA.names}
    start_ns = int(rng.integers(10**17, 2 * 10**17))
    for track in tracks:
        keep = track["steps"] < OBSERVED if test else np.ones(len(track["steps"]), bool)
        steps = track["steps"][keep]
        n = len(steps)
        columns["observed"] += (steps < OBSERVED).tolist()
        columns["track_id"] += [track["track_id"]] * n
        columns["object_type"] += [track["object_type"]] * n
        columns["object_category"] += [track["category"]] * n
        columns["timestep"] += steps.tolist()
        columns["position_x"] += track["xy"][keep, 0].tolist()
        columns["position_y"] += track["xy"][keep, 1].tolist()
        columns["heading"] += track["heading"][keep].tolist()
        columns["velocity_x"] += track["velocity"][keep, 0].tolist()
        columns["velocity_y"] += track["velocity"][keep, 1].tolist()
    rows = len(columns["timestep"])
    columns["scenario_id"] = [scenario_id] * rows
    columns["start_timestamp"] = [start_ns] * rows
    columns["end_timestamp"] = [start_ns + (STEPS - 1) * 100_000_000] * rows
    columns["num_timestamps"] = [STEPS] * rows
    columns["focal_track_id"] = ["focal"] * rows
    columns["city"] = [CITY] * rows
    return pa.table(columns, schema=_SCHEMA), _map_json(start, heading, kappa)


_SCHEMA = pa.schema(
    [
        ("observed", pa.bool_()),
        ("track_id", pa.string()),
        ("object_type", pa.string()),
        ("object_category", pa.int64()),
        ("timestep", pa.int64()),
        ("position_x", pa.float64()),
        ("position_y", pa.float64()),
        ("heading", pa.float64()),
        ("velocity_x", pa.float64()),
        ("velocity_y", pa.float64()),
        ("scenario_id", pa.string()),
        ("start_timestamp", pa.int64()),
        ("end_timestamp", pa.int64()),
        ("num_timestamps", pa.int64()),
        ("focal_track_id", pa.string()),
        ("city", pa.string()),
    ]
)


def write_av2_dataset(root: Path, config: Av2SynthConfig | None = None) -> dict[str, int]:
    """Write the dataset (see the module docstring); returns scenarios per split."""
    config = config or Av2SynthConfig()
    root = Path(root)
    counts = {"train": config.train, "val": config.val, "test": config.test}
    for split, count in counts.items():
        for index in range(count):
            rng = np.random.default_rng([config.seed, sum(map(ord, split)), index])
            scenario_id = str(uuid.UUID(int=int(rng.integers(0, 2**63)) << 64 | index))
            table, archive = _scenario_table(rng, scenario_id, test=split == "test")
            folder = root / split / scenario_id
            folder.mkdir(parents=True, exist_ok=True)
            with atomic_path(folder / f"scenario_{scenario_id}.parquet") as tmp:
                pq.write_table(table, tmp)
            atomic_write_json(folder / f"log_map_archive_{scenario_id}.json", archive)
    atomic_write_json(
        root / SYNTHETIC_MARKER,
        {"generator": "trajbench synth --format av2", "seed": config.seed, "scenarios": counts},
    )
    return counts
