"""AV2 conversion parity with the ``av2`` package's own loaders.

On scenarios written by av2's serialiser, every converted history, future, heading and
velocity value equals ``load_argoverse_scenario_parquet``'s turned into the agent frame
(by hand here: x' = c dx - s dy, y' = s dx + c dy with theta = pi/2 - yaw_49), and every
lane point the centreline ``ArgoverseStaticMap.get_lane_segment_centerline`` computes,
to 1e-6 m (m/s, rad) at every point, the far ones included: the fixtures put
futures and lane points 50-125 m from the agent, where float32 would round by up to
4e-6 m (AV2 shards store float64).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import torch

from tests.av2_fixtures import write_dataset
from trajbench import schema
from trajbench.converters.av2 import convert_av2

map_api = pytest.importorskip("av2.map.map_api")
serialization = pytest.importorskip("av2.datasets.motion_forecasting.scenario_serialization")


TOLERANCE = 1e-6  # metres (m/s, rad), at every point
# the fixtures' far points: each check below must have seen a point this far away
FAR = 50.0


def _close(stored: np.ndarray, expected: np.ndarray, what: str) -> float:
    """Assert |stored - expected| <= 1e-6 everywhere; the largest |expected| (how far)."""
    expected = np.asarray(expected, np.float64)
    error = np.abs(np.asarray(stored, np.float64) - expected)
    assert error.size == 0 or error.max() <= TOLERANCE, f"{what}: max error {error.max()}"
    return float(np.linalg.norm(expected, axis=-1).max()) if expected.size else 0.0


def _local(points: np.ndarray, origin: np.ndarray, theta: float) -> np.ndarray:
    d = np.asarray(points, np.float64) - origin
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([c * d[..., 0] - s * d[..., 1], s * d[..., 0] + c * d[..., 1]], axis=-1)


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = write_dataset(tmp_path_factory.mktemp("av2") / "root")
    out = tmp_path_factory.mktemp("av2") / "shards"
    convert_av2(root, out, targets="scored")
    return root, out


def test_manifest_records_the_av2_grid(converted: tuple[Path, Path]) -> None:
    _, out = converted
    manifest = schema.manifest.Manifest.read(out)
    assert manifest.grid == schema.AV2_GRID == schema.TimeGrid(0.1, 50, 60)
    assert manifest.schema_version == "2.0"
    assert manifest.extra["av2"]["future_masked_splits"] == ["test"]
    table = schema.read_split(out, "train")
    assert schema.time_grid_of(table) == schema.AV2_GRID
    # double-precision coordinates, recorded in the manifest and in every shard
    assert manifest.floats == manifest.float_type == "float64"
    assert schema.float_type_of(table) == "float64"
    for name in ("target_history", "lane_points", "target_velocity", "neighbor_future"):
        assert table.schema.field(name).type == pa.list_(pa.float64()), name
    assert "target_size" not in table.column_names  # AV2 gives no object sizes


def test_tracks_equal_av2_loader_in_agent_frame(converted: tuple[Path, Path]) -> None:
    root, out = converted
    checked, farthest = 0, 0.0
    for split in ("train", "val"):
        for row in schema.iter_samples(schema.read_split(out, split)):
            folder = root / split / row["scene_name"]
            scenario = serialization.load_argoverse_scenario_parquet(
                folder / f"scenario_{row['scene_name']}.parquet"
            )
            track = next(t for t in scenario.tracks if t.track_id == row["instance_token"])
            by_step = {s.timestep: s for s in track.object_states}
            now = by_step[49]
            origin = np.asarray(now.position, np.float64)
            theta = np.pi / 2 - now.heading
            assert row["rotation"] == pytest.approx(theta, abs=1e-12)
            assert (row["origin_x"], row["origin_y"]) == tuple(origin)
            for steps, positions, mask in (
                (range(50), row["target_history"], row["target_history_mask"]),
                (range(50, 110), row["target_future"], row["target_future_mask"]),
            ):
                valid = np.array([t in by_step for t in steps])
                np.testing.assert_array_equal(mask, valid)
                expected = _local(
                    [by_step[t].position for t in steps if t in by_step], origin, theta
                )
                farthest = max(farthest, _close(positions[mask], expected, "position"))
                assert not positions[~mask].any()
            both = np.concatenate([row["target_history_mask"], row["target_future_mask"]])
            steps_present = [t for t in range(110) if t in by_step]
            heading = np.array([by_step[t].heading + theta for t in steps_present])
            turned = np.angle(np.exp(1j * (row["target_heading"][both] - heading)))
            assert np.abs(turned).max() <= TOLERANCE
            velocity = _local([by_step[t].velocity for t in steps_present], np.zeros(2), theta)
            _close(row["target_velocity"][both], velocity, "velocity")
            category = {"FOCAL_TRACK": 3, "SCORED_TRACK": 2}[track.category.name]
            assert row["target_category"] == category
            checked += 1
    assert checked == 9  # 3 scenarios x (focal + two scored tracks)
    assert farthest > FAR


def test_neighbour_futures_and_categories(converted: tuple[Path, Path]) -> None:
    root, out = converted
    row = next(iter(schema.iter_samples(schema.read_split(out, "val"))))
    scenario = serialization.load_argoverse_scenario_parquet(
        root / "val" / row["scene_name"] / f"scenario_{row['scene_name']}.parquet"
    )
    tracks = {t.track_id: t for t in scenario.tracks}
    farthest = 0.0
    origin, theta = np.array([row["origin_x"], row["origin_y"]]), float(row["rotation"])
    assert "cone" not in row["neighbor_id"]  # a static object is no agent
    for j, track_id in enumerate(row["neighbor_id"]):
        by_step = {s.timestep: s for s in tracks[track_id].object_states}
        valid = np.array([t in by_step for t in range(50, 110)])
        np.testing.assert_array_equal(row["neighbor_future_mask"][j], valid)
        expected = _local(
            [by_step[t].position for t in range(50, 110) if t in by_step], origin, theta
        )
        seen = _close(row["neighbor_future"][j][valid], expected, "neighbour future")
        farthest = max(farthest, seen)
        assert row["neighbor_category"][j] == tracks[track_id].category.value
    assert farthest > 2 * FAR


def test_lane_points_equal_av2_centerlines(converted: tuple[Path, Path]) -> None:
    root, out = converted
    seen_lanes, farthest = 0, 0.0
    for row in schema.iter_samples(schema.read_split(out, "train")):
        folder = root / "train" / row["scene_name"]
        static_map = map_api.ArgoverseStaticMap.from_json(
            folder / f"log_map_archive_{row['scene_name']}.json"
        )
        origin, theta = np.array([row["origin_x"], row["origin_y"]]), float(row["rotation"])
        tokens = row["lane_token"]
        for token in set(tokens):
            line = static_map.get_lane_segment_centerline(int(token))[:, :2]
            pieces = [i for i, t in enumerate(tokens) if t == token]
            joined = np.concatenate(
                [
                    row["lane_points"][i][row["lane_point_mask"][i]][(1 if k else 0) :]
                    for k, i in enumerate(pieces)
                ]
            )
            seen = _close(joined, _local(line, origin, theta), f"lane {token}")
            farthest = max(farthest, seen)
            lane = static_map.vector_lane_segments[int(token)]
            first = pieces[0]
            assert bool(row["lane_is_connector"][first]) == lane.is_intersection
            assert row["lane_type"][first] == schema.LANE_TYPES[lane.lane_type.value]
            seen_lanes += 1
        # 102 leads into 103 / 104 and follows 101: the sample's indices say so
        where = {t: tokens.index(t) for t in ("101", "102", "103") if t in tokens}
        if len(where) == 3:
            assert row["lane_predecessor"][where["102"]] == where["101"]
            assert row["lane_successor"][where["102"]] == where["103"]
    assert seen_lanes >= 12
    assert farthest > FAR


def test_test_split_has_future_masked(converted: tuple[Path, Path]) -> None:
    _, out = converted
    rows = list(schema.iter_samples(schema.read_split(out, "test")))
    assert rows and all(not r["target_future_mask"].any() for r in rows)
    assert all(r["target_history_mask"].all() for r in rows if r["target_category"] == 3)


def test_loader_hands_float32(converted: tuple[Path, Path]) -> None:
    """The loader rounds the float64 shards to float32 for the models, value for value."""
    from trajbench.data import ShardDataset

    _, out = converted
    stored = list(schema.iter_samples(schema.read_split(out, "train")))
    dataset = ShardDataset(out, "train")
    for name in ("target_history", "target_future", "lane_points", "neighbor_future"):
        assert stored[0][name].dtype == np.float64
        assert dataset[0][name].dtype == np.float32
        np.testing.assert_array_equal(dataset[0][name], stored[0][name].astype(np.float32))
    batch = dataset.collate(dataset.samples[:2])
    assert batch.agent_history.dtype == batch.lane_points.dtype == batch.future.dtype
    assert batch.future.dtype == torch.float32
