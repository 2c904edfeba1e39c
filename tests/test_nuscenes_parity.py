"""Parity of the nuScenes converter with the official devkit, sample by sample.

On the shared synthetic dataroot (trajbench.converters.synthetic, six scenes), for every sample of
every prediction split: the sample set equals ``get_prediction_challenge_split``; the
history and future in the agent frame equal ``PredictHelper.get_past_for_agent`` /
``get_future_for_agent`` (the devkit's past is most recent first); neighbour histories
equal the devkit's past of those instances (global frame); lane centrelines equal
``NuScenesMap.discretize_lanes`` and every stored lane segment is a piece of them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("nuscenes")

from nuscenes import NuScenes  # noqa: E402
from nuscenes.eval.common.utils import quaternion_yaw  # noqa: E402
from nuscenes.eval.prediction.splits import get_prediction_challenge_split  # noqa: E402
from nuscenes.map_expansion.map_api import NuScenesMap  # noqa: E402
from nuscenes.prediction import PredictHelper  # noqa: E402
from pyquaternion import Quaternion  # noqa: E402

from trajbench import schema  # noqa: E402
from trajbench.converters.common import ConvertConfig  # noqa: E402
from trajbench.converters.nuscenes import convert_nuscenes  # noqa: E402
from trajbench.converters.nuscenes_map import discretize_lane_poses, load_map_json, map_path  # noqa: E402

SPLITS = list(schema.PREDICTION_SPLITS)
TOLERANCE_M = 1e-4


@pytest.fixture(scope="module")
def dataroot(synthetic_dataroot: Path) -> Path:
    """The session's shared synthetic dataroot (tests/conftest.py): 6 scenes, 4 locations."""
    return synthetic_dataroot


@pytest.fixture(scope="module")
def converted(dataroot: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("parity-shards")
    # every split, including the mini ones whose scenes this trainval dataroot contains
    convert_nuscenes(dataroot, out, version="v1.0-trainval", splits=SPLITS, progress=False)
    return out


@pytest.fixture(scope="module")
def helper(dataroot: Path) -> PredictHelper:
    return PredictHelper(NuScenes("v1.0-trainval", dataroot=str(dataroot), verbose=False))


def _rows(out: Path, split: str) -> list[dict]:
    return list(schema.iter_samples(schema.read_split(out, split)))


@pytest.mark.parametrize("split", SPLITS)
def test_sample_set_equals_the_devkit_split(dataroot: Path, converted: Path, split: str) -> None:
    expected = get_prediction_challenge_split(split, dataroot=str(dataroot))
    assert expected, f"the fixture should put entries in {split}"
    got = [row["sample_id"] for row in _rows(converted, split)]
    assert sorted(got) == sorted(expected)


@pytest.mark.parametrize("split", SPLITS)
def test_history_and_future_equal_the_devkit(
    converted: Path, helper: PredictHelper, split: str
) -> None:
    rows = _rows(converted, split)
    assert rows
    for row in rows:
        instance, sample = row["instance_token"], row["sample_token"]
        past = helper.get_past_for_agent(instance, sample, seconds=2, in_agent_frame=True)
        future = helper.get_future_for_agent(instance, sample, seconds=6, in_agent_frame=True)
        n = len(past)
        h = schema.HISTORY_STEPS
        expected_mask = np.arange(h) >= h - 1 - n
        np.testing.assert_array_equal(
            row["target_history_mask"], expected_mask, err_msg=row["sample_id"]
        )
        np.testing.assert_allclose(row["target_history"][-1], [0.0, 0.0], atol=TOLERANCE_M)
        if n:
            # ours: oldest first, current last; the devkit's: most recent first
            ours = row["target_history"][h - 1 - n : h - 1][::-1]
            np.testing.assert_allclose(ours, past, atol=TOLERANCE_M, err_msg=row["sample_id"])
        np.testing.assert_array_equal(
            row["target_future_mask"], np.arange(schema.FUTURE_STEPS) < len(future)
        )
        np.testing.assert_allclose(
            row["target_future"][: len(future)], future, atol=TOLERANCE_M, err_msg=row["sample_id"]
        )
        # the stored transform is the devkit's agent frame
        ann = helper.get_sample_annotation(instance, sample)
        np.testing.assert_allclose(
            [row["origin_x"], row["origin_y"]], ann["translation"][:2], atol=1e-9
        )
        yaw = quaternion_yaw(Quaternion(ann["rotation"]))
        assert row["rotation"] == pytest.approx(np.pi / 2 - yaw, abs=1e-9)


def test_some_samples_have_short_histories(converted: Path) -> None:
    masks = np.stack(
        [row["target_history_mask"] for split in SPLITS for row in _rows(converted, split)]
    )
    assert (~masks).any(), "the parity check should cover padded histories"


def test_neighbour_histories_equal_the_devkit(converted: Path, helper: PredictHelper) -> None:
    checked = 0
    for row in _rows(converted, "train"):
        origin, rotation = (row["origin_x"], row["origin_y"]), row["rotation"]
        for k, token in enumerate(row["neighbor_id"]):
            mask = row["neighbor_history_mask"][k]
            points = schema.to_global(row["neighbor_history"][k], origin, rotation)
            current = helper.get_sample_annotation(token, row["sample_token"])["translation"][:2]
            past = helper.get_past_for_agent(
                token, row["sample_token"], seconds=2, in_agent_frame=False
            )
            n = len(past)
            np.testing.assert_array_equal(
                mask, np.arange(schema.HISTORY_STEPS) >= schema.HISTORY_STEPS - 1 - n
            )
            np.testing.assert_allclose(points[-1], current, atol=1e-3)  # float32 local coordinates
            if n:
                np.testing.assert_allclose(points[-1 - n : -1][::-1], past, atol=1e-3)
            checked += 1
    assert checked > 50


@pytest.mark.parametrize("resolution", [1.0, 0.5])
def test_lane_centrelines_equal_discretize_lanes(dataroot: Path, resolution: float) -> None:
    for location in ("boston-seaport", "singapore-onenorth"):
        devkit_map = NuScenesMap(dataroot=str(dataroot), map_name=location)
        tokens = [r["token"] for r in devkit_map.lane + devkit_map.lane_connector]
        expected = devkit_map.discretize_lanes(tokens, resolution)
        data = load_map_json(map_path(dataroot, location))
        for token in tokens:
            ours = discretize_lane_poses(data["arcline_path_3"].get(token, []), resolution)
            reference = np.asarray(expected[token], dtype=np.float64).reshape(-1, 3)
            assert ours.shape == reference.shape, token
            np.testing.assert_allclose(ours[:, :2], reference[:, :2], atol=1e-9, err_msg=token)
            dyaw = (ours[:, 2] - reference[:, 2] + np.pi) % (2 * np.pi) - np.pi
            np.testing.assert_allclose(dyaw, 0.0, atol=1e-9)


def test_stored_lane_segments_are_pieces_of_the_devkit_lanes(
    dataroot: Path, converted: Path
) -> None:
    config = ConvertConfig()
    lanes: dict[str, np.ndarray] = {}
    connectors: dict[str, set[str]] = {}
    for row in _rows(converted, "val")[:20]:
        if row["location"] not in connectors:
            devkit_map = NuScenesMap(dataroot=str(dataroot), map_name=row["location"])
            tokens = [r["token"] for r in devkit_map.lane + devkit_map.lane_connector]
            for token, poses in devkit_map.discretize_lanes(tokens, config.lane_resolution).items():
                lanes[token] = np.asarray(poses, dtype=np.float64).reshape(-1, 3)[:, :2]
            connectors[row["location"]] = {r["token"] for r in devkit_map.lane_connector}
        assert row["lane_count"] > 0
        origin, rotation = (row["origin_x"], row["origin_y"]), row["rotation"]
        for k, token in enumerate(row["lane_token"]):
            valid = row["lane_point_mask"][k]
            points = schema.to_global(row["lane_points"][k][valid], origin, rotation)
            reference = lanes[token]
            stride = config.lane_segment_points - 1
            start = int(np.argmin(np.linalg.norm(reference[::stride] - points[0], axis=1))) * stride
            np.testing.assert_allclose(points, reference[start : start + len(points)], atol=1e-3)
            assert bool(row["lane_is_connector"][k]) == (token in connectors[row["location"]])
