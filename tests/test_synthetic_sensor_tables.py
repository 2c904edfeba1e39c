"""Synthetic dataroots carry a front camera and ego poses the way nuScenes does.

Per keyframe one ``CAM_FRONT`` key-frame ``sample_data`` record whose ``ego_pose`` has
its token and timestamp, and one ``calibrated_sensor`` record per scene; the official
devkit loads them and links every sample to them (what trajdata's nuScenes loader reads
for the ego). The ego pose is recovered from the agents' simulated distances to the ego
(:func:`trajbench.converters.synthetic.records.ego_track`), and writing these tables changes no
other file.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from nuscenes.nuscenes import NuScenes
from pyquaternion import Quaternion

from trajbench.converters.synthetic import SynthConfig, write_dataroot
from trajbench.converters.synthetic import writer as synthetic_writer
from trajbench.converters.synthetic.names import LOCATION_CYCLE, STATS_FILE
from trajbench.converters.synthetic.records import _solve_position, ego_track
from trajbench.converters.synthetic.road_map import build_map
from trajbench.converters.synthetic.scene import simulate_scene
from trajbench.converters.synthetic.traffic import Agent, SceneResult

SENSOR_TABLES = ("calibrated_sensor", "ego_pose", "sample_data")


@pytest.fixture(scope="module")
def nusc(synthetic_dataroot: Path) -> NuScenes:
    return NuScenes("v1.0-trainval", dataroot=str(synthetic_dataroot), verbose=False)


def test_every_sample_links_to_a_front_camera_keyframe_and_its_ego_pose(nusc: NuScenes) -> None:
    assert len(nusc.sample_data) == len(nusc.ego_pose) == len(nusc.sample) > 0
    assert len(nusc.calibrated_sensor) == len(nusc.scene)
    for sample in nusc.sample:
        assert set(sample["data"]) == {"CAM_FRONT"}
        data = nusc.get("sample_data", sample["data"]["CAM_FRONT"])
        assert data["is_key_frame"] and data["sample_token"] == sample["token"]
        assert data["channel"] == "CAM_FRONT" and data["sensor_modality"] == "camera"
        assert data["timestamp"] == sample["timestamp"]
        pose = nusc.get("ego_pose", data["ego_pose_token"])
        assert pose["token"] == data["token"] and pose["timestamp"] == data["timestamp"]
        assert len(pose["translation"]) == 3 and len(pose["rotation"]) == 4
        assert abs(np.linalg.norm(pose["rotation"]) - 1.0) < 1e-5
        calibrated = nusc.get("calibrated_sensor", data["calibrated_sensor_token"])
        assert np.array(calibrated["camera_intrinsic"]).shape == (3, 3)


def test_sample_data_chains_follow_the_sample_chains(nusc: NuScenes) -> None:
    for scene in nusc.scene:
        token, previous_data, calibrations = scene["first_sample_token"], "", set()
        while token:
            sample = nusc.get("sample", token)
            data = nusc.get("sample_data", sample["data"]["CAM_FRONT"])
            assert data["prev"] == previous_data
            if previous_data:
                assert nusc.get("sample_data", previous_data)["next"] == data["token"]
            calibrations.add(data["calibrated_sensor_token"])
            previous_data, token = data["token"], sample["next"]
        assert nusc.get("sample_data", previous_data)["next"] == ""
        assert len(calibrations) == 1  # one front-camera calibration per scene


def test_ego_heading_follows_its_motion(nusc: NuScenes) -> None:
    moving = aligned = 0
    for scene in nusc.scene:
        poses = []
        token = scene["first_sample_token"]
        while token:
            sample = nusc.get("sample", token)
            data = nusc.get("sample_data", sample["data"]["CAM_FRONT"])
            poses.append(nusc.get("ego_pose", data["ego_pose_token"]))
            token = sample["next"]
        xy = np.array([p["translation"][:2] for p in poses])
        yaw = np.array([Quaternion(p["rotation"]).yaw_pitch_roll[0] for p in poses])
        step = np.diff(xy, axis=0)
        fast = np.linalg.norm(step, axis=1) > 1.0  # over 2 m/s between keyframes
        heading = np.column_stack([np.cos(yaw[:-1]), np.sin(yaw[:-1])])
        cosine = np.sum(heading * step, axis=1) / np.maximum(np.linalg.norm(step, axis=1), 1e-9)
        moving += int(fast.sum())
        aligned += int((cosine[fast] > np.cos(np.radians(20))).sum())
    assert moving > 0 and aligned == moving


def test_solve_position_by_hand() -> None:
    points = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    ranges = np.linalg.norm(points - [3.0, 4.0], axis=1)  # 5, sqrt(65), sqrt(45), sqrt(85)
    assert np.allclose(_solve_position(points, ranges), [3.0, 4.0], atol=1e-9)
    assert _solve_position(points[:2], ranges[:2]) is None
    collinear = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]])
    assert _solve_position(collinear, np.array([5.0, 4.0, 6.0])) is None


def test_ego_track_extrapolates_past_the_last_agents_at_constant_velocity() -> None:
    """Ego at (2k, 1) m at keyframe k of 12; three standing agents seen at 0..7 only."""
    frames = 12
    ego = np.column_stack([2.0 * np.arange(frames), np.ones(frames)])
    agents = []
    for place in ([0.0, 20.0], [15.0, -10.0], [30.0, 15.0]):
        xy = np.tile(place, (8, 1))
        agents.append(
            Agent(
                category="movable_object.barrier",
                size=(0.5, 0.5, 1.0),
                first=0,
                xy=xy,
                yaw=np.zeros(8),
                speed=np.zeros(8),
                distance=np.linalg.norm(xy - ego[:8], axis=1),
                kind="static",
            )
        )
    result = SceneResult(
        location="boston-seaport",
        times=np.arange(frames) * 500_000,
        agents=agents,
        description="",
    )
    xy, yaw = ego_track(result)
    assert np.allclose(xy, ego, atol=1e-6)
    assert np.allclose(yaw, 0.0, atol=1e-6)  # heading +x


def test_ego_pose_matches_the_simulated_distances() -> None:
    """Every annotation's simulated distance to the ego against the recovered ego pose
    (boxes carry annotation error, so the fit is within decimetres, not exact)."""
    config = SynthConfig(scenes=1, seed=5)
    errors = []
    for place in range(2):
        smap = build_map(LOCATION_CYCLE[place], 5, config.grid, config.city_map)
        result = simulate_scene(smap, np.random.default_rng([5, 1, place]), config)
        xy, _ = ego_track(result)
        for agent in result.agents:
            ego = xy[agent.first : agent.first + len(agent.xy)]
            errors.append(np.abs(np.linalg.norm(agent.xy - ego, axis=1) - agent.distance))
    error = np.concatenate(errors)
    assert np.median(error) < 0.2 and np.percentile(error, 90) < 1.0


def _hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_sensor_tables_change_no_other_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = SynthConfig(scenes=2, seed=3, grid=2, location="singapore-onenorth")
    full = _hashes(write_dataroot(tmp_path / "full", config))

    def no_sensor_records(*args: object) -> tuple[dict[str, str], list[object], list[object]]:
        return {"token": "0" * 32}, [], []

    monkeypatch.setattr(synthetic_writer, "_sensor_records", no_sensor_records)
    bare = _hashes(write_dataroot(tmp_path / "bare", config))
    assert full.keys() == bare.keys()
    differing = {name for name in full if full[name] != bare[name]}
    tables = {f"v1.0-trainval/{t}.json" for t in SENSOR_TABLES}
    assert differing == tables | {STATS_FILE}
    # the statistics differ only in the sizes of the three tables
    stats = [json.loads((tmp_path / d / STATS_FILE).read_text()) for d in ("full", "bare")]
    for one in stats:
        sizes = one["synthetic"]["json_bytes"]
        assert all(sizes.pop(f"{t}.json") > 0 for t in SENSOR_TABLES)
    assert stats[0] == stats[1]
