"""A tiny, deterministic trajbench shard folder for tests (reusable by any test file).

:func:`write_shard_folder` writes ``manifest.json``, one shard per split and, optionally,
``maps/<location>.drivable.wkb``, through :func:`trajbench.schema.write_shard`.

The motion is simple but learnable. Every target drives at a constant speed ``v``
(3-14 m/s) along a path of curvature ``kappa(s)`` (s = arc length, s = 0 now), in the
agent frame (heading along +y, left = -x). Three kinds, in turn:

- ``straight``: kappa = 0 everywhere;
- ``curve``: a constant kappa, already visible in the history; |kappa| is
  0.4-1.0 times min(0.05, 2.5 / v^2) 1/m (lateral acceleration <= 2.5 m/s^2);
- ``turn``: straight up to ``s_turn`` (0-10 m ahead), then a constant kappa; the
  history is straight, so only the lanes say that a turn comes (a straight branch is
  drawn too, and the target takes the turn).

Positions follow from integrating the heading ``phi(s) = integral kappa``:
``x(s) = -integral sin(phi)``, ``y(s) = integral cos(phi)``. The target's own lane runs
along its path from s = -30 m to s = 90 m, cut into segments of ``P`` points 1 m apart;
a parallel lane lies 3.5 m to the right. Two neighbours share the motion: one ahead
in the target's lane, one beside it in the parallel lane. Gaussian noise (5 cm) is
added to observed positions. Some targets have only 2-4 past points (masked).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from trajbench import schema

LOCATION = "fixture-town"
SOURCE = "fixture"
DEFAULT_SPLITS: Mapping[str, int] = {"mini_train": 64, "mini_val": 24}
_DT = 1.0 / schema.SAMPLE_RATE_HZ
_STEP = 1.0  # m between lane points


def _path(s: np.ndarray, kind: str, kappa: float, s_turn: float) -> tuple[np.ndarray, np.ndarray]:
    """Points [len(s), 2] and headings phi [len(s)] at arc lengths s (agent frame)."""
    if kind == "straight":
        phi = np.zeros_like(s)
    elif kind == "curve":
        phi = kappa * s
    else:  # "turn": straight until s_turn, then constant curvature
        phi = kappa * np.clip(s - s_turn, 0.0, None)
    x = np.empty_like(s)
    y = np.empty_like(s)
    for i, si in enumerate(s):
        # closed forms of the integrals above, piecewise for the turn
        if kind == "straight" or kappa == 0.0:
            x[i], y[i] = 0.0, si
        elif kind == "curve":
            x[i] = -(1.0 - math.cos(kappa * si)) / kappa
            y[i] = math.sin(kappa * si) / kappa
        else:
            if si <= s_turn:
                x[i], y[i] = 0.0, si
            else:
                d = si - s_turn
                x[i] = -(1.0 - math.cos(kappa * d)) / kappa
                y[i] = s_turn + math.sin(kappa * d) / kappa
    return np.stack([x, y], axis=-1), phi


def _offset(points: np.ndarray, phi: np.ndarray, right: float) -> np.ndarray:
    """Shift points ``right`` metres to the right of heading phi (right = (cos, sin))."""
    normal = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    result: np.ndarray = points + right * normal
    return result


def _segments(line: np.ndarray, points_per_segment: int) -> list[np.ndarray]:
    """Consecutive segments of ``points_per_segment`` points sharing their end points."""
    step = points_per_segment - 1
    out = []
    for start in range(0, len(line) - 1, step):
        seg = line[start : start + points_per_segment]
        if len(seg) >= 2:
            out.append(seg)
    return out


def make_sample(split: str, index: int, seed: int, lane_segment_points: int) -> dict[str, Any]:
    """One schema row (flat numpy arrays allowed) for sample ``index`` of ``split``."""
    rng = np.random.default_rng([seed, sum(map(ord, split)), index])
    kind = ("straight", "curve", "turn")[index % 3]
    speed = float(rng.uniform(3.0, 14.0))
    # lateral acceleration v^2 * kappa of at most 2.5 m/s^2, radius at least 20 m
    kappa = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.4, 1.0) * min(0.05, 2.5 / speed**2))
    s_turn = float(rng.uniform(0.0, 10.0))
    h, f, p = schema.HISTORY_STEPS, schema.FUTURE_STEPS, lane_segment_points

    s_hist = speed * _DT * np.arange(-(h - 1), 1, dtype=np.float64)
    s_fut = speed * _DT * np.arange(1, f + 1, dtype=np.float64)
    hist, _ = _path(s_hist, kind, kappa, s_turn)
    fut, _ = _path(s_fut, kind, kappa, s_turn)
    hist = hist + rng.normal(0.0, 0.05, hist.shape)
    hist[-1] = 0.0  # the current position is the frame origin
    fut = fut + rng.normal(0.0, 0.05, fut.shape)
    hist_mask = np.ones(h, bool)
    if index % 5 == 4:
        missing = int(rng.integers(1, 4))
        hist_mask[:missing] = False
        hist[:missing] = 0.0

    # Lanes: own lane along the path, a parallel lane on the right, a straight branch
    s_lane = np.arange(-30.0, 90.0 + 1e-9, _STEP)
    own, phi = _path(s_lane, kind, kappa, s_turn)
    lanes: list[tuple[str, np.ndarray, bool]] = []
    lanes += [("own", seg, False) for seg in _segments(own, p)]
    lanes += [("right", seg, False) for seg in _segments(_offset(own, phi, 3.5), p)]
    if kind == "turn":
        s_branch = np.arange(s_turn, 90.0 + 1e-9, _STEP)
        branch = np.stack([np.zeros_like(s_branch), s_branch], axis=-1)
        lanes += [("branch", seg, True) for seg in _segments(branch, p)]
    # nearest first, as the converters order them
    distance = [float(np.min(np.linalg.norm(seg, axis=-1))) for _, seg, _ in lanes]
    order = np.argsort(distance, kind="stable")
    lanes = [lanes[i] for i in order]
    lane_points = np.zeros((len(lanes), p, 2), np.float32)
    lane_point_mask = np.zeros((len(lanes), p), bool)
    for j, (_, seg, _) in enumerate(lanes):
        lane_points[j, : len(seg)] = seg
        lane_point_mask[j, : len(seg)] = True
    # predecessor: the segment of the same lane whose last point is this one's first
    predecessor = np.full(len(lanes), -1, np.int32)
    for j, (name, seg, _) in enumerate(lanes):
        for i, (other, oseg, _) in enumerate(lanes):
            if i != j and other == name and np.allclose(oseg[-1], seg[0]):
                predecessor[j] = i
    flat = lane_points.reshape(-1, 2)
    flat_mask = lane_point_mask.reshape(-1)
    dist = np.linalg.norm(fut[:, None, :] - flat[None, :, :], axis=-1)
    dist[:, ~flat_mask] = np.inf
    lane_label = (np.argmin(dist, axis=1) // p).astype(np.int32)

    # Neighbours: one ahead in the same lane, one beside in the right lane
    ahead = float(rng.uniform(10.0, 20.0))
    n_speed = speed * float(rng.uniform(0.9, 1.1))
    s_n = ahead + n_speed * _DT * np.arange(-(h - 1), 1, dtype=np.float64)
    n1, _ = _path(s_n, kind, kappa, s_turn)
    s_n2 = float(rng.uniform(-5.0, 5.0)) + speed * _DT * np.arange(-(h - 1), 1, dtype=np.float64)
    p2, phi2 = _path(s_n2, kind, kappa, s_turn)
    n2 = _offset(p2, phi2, 3.5)
    neighbor_history = np.stack([n1, n2]).astype(np.float32)

    yaw = float(rng.uniform(-math.pi, math.pi))
    origin = rng.uniform(0.0, 400.0, 2)
    rotation = math.pi / 2.0 - yaw
    scene = index // 8
    return {
        "sample_id": f"{split}-inst{index:04d}_{split}-samp{index:04d}",
        "split": split,
        "source": SOURCE,
        "scene_name": f"scene-{scene:04d}",
        "location": LOCATION,
        "instance_token": f"{split}-inst{index:04d}",
        "sample_token": f"{split}-samp{index:04d}",
        "timestamp": 1_500_000_000_000_000 + index * 500_000,
        "frame": "agent",
        "origin_x": float(origin[0]),
        "origin_y": float(origin[1]),
        "origin_yaw": yaw,
        "rotation": rotation,
        "target_history": hist.astype(np.float32),
        "target_history_mask": hist_mask,
        "target_future": fut.astype(np.float32),
        "target_future_mask": np.ones(f, bool),
        "target_type": schema.AGENT_TYPES["vehicle"],
        "neighbor_count": 2,
        "neighbor_id": [f"{split}-n{index:04d}a", f"{split}-n{index:04d}b"],
        "neighbor_type": np.zeros(2, np.int8),
        "neighbor_history": neighbor_history,
        "neighbor_history_mask": np.ones((2, h), bool),
        "lane_count": len(lanes),
        "lane_points": lane_points,
        "lane_point_mask": lane_point_mask,
        "lane_token": [f"{split}-{index:04d}-{name}-{j}" for j, (name, _, _) in enumerate(lanes)],
        "lane_is_connector": np.array([c for _, _, c in lanes], bool),
        "lane_has_predecessor": predecessor >= 0,
        "lane_predecessor": predecessor,
        "lane_label": lane_label,
    }


def write_shard_folder(
    root: Path | str,
    splits: Mapping[str, int] | None = None,
    seed: int = 0,
    lane_segment_points: int = 10,
    with_maps: bool = True,
) -> Path:
    """Write a shard folder: ``manifest.json``, ``<split>/shard-00000.parquet``, maps.

    ``splits`` maps split name -> sample count (default 64 ``mini_train``, 24
    ``mini_val``). With ``with_maps``, ``maps/fixture-town.drivable.wkb`` holds the
    union of every sample's lanes buffered by 2.5 m, in global coordinates.
    Same arguments -> byte-identical Parquet content.
    """
    root = Path(root)
    splits = dict(DEFAULT_SPLITS if splits is None else splits)
    lane_areas = []
    for split, count in splits.items():
        rows = [make_sample(split, i, seed, lane_segment_points) for i in range(count)]
        schema.write_shard(rows, root / split / "shard-00000.parquet", lane_segment_points)
        if with_maps:
            from shapely.geometry import LineString

            for row in rows:
                for seg, mask in zip(row["lane_points"], row["lane_point_mask"], strict=True):
                    pts = schema.to_global(
                        seg[mask], (row["origin_x"], row["origin_y"]), row["rotation"]
                    )
                    lane_areas.append(LineString(pts).buffer(2.5))
    if with_maps:
        from shapely import wkb
        from shapely.ops import unary_union

        area = unary_union(lane_areas)
        schema.atomic_write_bytes(root / "maps" / f"{LOCATION}.drivable.wkb", wkb.dumps(area))
    manifest = {
        "schema_version": schema.SCHEMA_VERSION,
        "source": SOURCE,
        "lane_segment_points": lane_segment_points,
        "splits": splits,
        "converter": {"name": "tests.shard_fixtures", "seed": seed},
    }
    schema.atomic_write_json(root / "manifest.json", manifest)
    return root
