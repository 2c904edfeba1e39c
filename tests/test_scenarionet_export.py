"""One synthetic scene set through both converters: nuScenes directly, and via ScenarioNet pickles.

The synthetic dataroot (3 v1.0-mini scenes) is converted by ``trajbench.converters.nuscenes``
(targets = the official-format prediction split the generator writes) and, after
:func:`nuscenes_dataroot_to_scenarionet`, by ``trajbench.converters.scenarionet`` (targets = its
own selection rules). Where both pick a sample, everything the two sources share must
agree; the known differences are asserted as such.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely

from trajbench import schema
from trajbench.converters.common import ConvertConfig
from trajbench.converters.geometry import point_to_polyline_distance
from trajbench.converters.nuscenes import convert_nuscenes
from trajbench.converters.nuscenes_map import load_location_map, load_map_json, map_path
from trajbench.converters.scenarionet import (
    DEFAULT_MIN_DISPLACEMENT,
    convert_scenarionet,
    load_pickle,
)
from trajbench.converters.scenarionet.export import (
    interpolate_keyframes,
    nuscenes_dataroot_to_scenarionet,
)
from trajbench.converters.synthetic import SynthConfig, write_dataroot

CYCLIST = schema.AGENT_TYPES["cyclist"]


@pytest.fixture(scope="module")
def both(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("cross")
    dataroot = write_dataroot(root / "dataroot", SynthConfig(scenes=3, version="v1.0-mini", seed=0))
    nuscenes_dataroot_to_scenarionet(dataroot, "v1.0-mini", root / "scenarionet")
    convert_nuscenes(
        dataroot, root / "via-nuscenes", version="v1.0-mini", config=ConvertConfig(), progress=False
    )
    convert_scenarionet(
        root / "scenarionet", root / "via-scenarionet", ConvertConfig(), progress=False
    )
    return {
        "dataroot": dataroot,
        "pickles": root / "scenarionet",
        "nuscenes": root / "via-nuscenes",
        "scenarionet": root / "via-scenarionet",
    }


def _track_points(sample: dict) -> np.ndarray:
    """Valid history and future points of the target (agent frame, current = origin)."""
    return np.concatenate(
        [
            sample["target_history"][sample["target_history_mask"]],
            sample["target_future"][sample["target_future_mask"]],
        ]
    )


def _path_length(sample: dict) -> float:
    return float(np.linalg.norm(np.diff(_track_points(sample), axis=0), axis=1).sum())


def _max_displacement(sample: dict) -> float:
    return float(np.linalg.norm(_track_points(sample), axis=1).max())


def _samples(root: Path, split: str) -> dict[str, dict]:
    return {s["sample_id"]: s for s in schema.iter_samples(schema.read_split(root, split))}


def test_exported_pickles_have_the_scenarionet_layout(both: dict[str, Path]) -> None:
    files = sorted(both["pickles"].glob("sd_nuscenes_*.pkl"))
    assert [f.name for f in files] == [
        f"sd_nuscenes_v1.0-mini_scene-{n}.pkl" for n in ("0061", "0103", "0655")
    ]
    scenario = load_pickle(files[0])  # the restricted unpickler reads them
    assert set(scenario) == {
        "id",
        "version",
        "length",
        "metadata",
        "tracks",
        "dynamic_map_states",
        "map_features",
    }
    assert scenario["version"] == "nuscenesv1.0-mini" and scenario["metadata"]["sample_rate"] == 0.1
    keyframes = len(scenario["metadata"]["nuscenes_sample_tokens"])
    assert scenario["length"] == 5 * (keyframes - 1) + 1
    types = {f["type"] for f in scenario["map_features"].values()}
    assert types == {"LANE_SURFACE_STREET", "ROAD_LINE_SOLID_SINGLE_WHITE"}
    lanes = [f for f in scenario["map_features"].values() if f["type"] == "LANE_SURFACE_STREET"]
    assert any("polygon" in f for f in lanes) and any("polygon" not in f for f in lanes)
    assert set(load_pickle(both["pickles"] / "dataset_summary.pkl")) == {f.name for f in files}
    manifest = schema.read_manifest(both["scenarionet"])
    assert manifest["data_source"] == "synthetic nuScenes-format dataroot via ScenarioNet"


def test_interpolation_is_scenarionets() -> None:
    xy = np.array([[0.0, 0.0], [5.0, 10.0], [9.0, 9.0], [20.0, 0.0]])
    valid = np.array([True, True, False, True])
    out, out_valid = interpolate_keyframes(xy, valid)
    assert out_valid.tolist() == [True] * 6 + [False] * 9 + [True]
    np.testing.assert_allclose(out[:6], np.linspace([0.0, 0.0], [5.0, 10.0], 6))
    np.testing.assert_allclose(out[15], [20.0, 0.0])
    assert np.all(out[6:15] == 0.0)
    heading, _ = interpolate_keyframes(np.array([3.0, -3.0]), np.array([True, True]), angular=True)
    assert np.all(np.abs(heading) >= 3.0 - 1e-12)  # the short way, across +-pi
    np.testing.assert_allclose(heading[[0, 5]], [3.0, -3.0])


def test_same_samples_through_both_converters(both: dict[str, Path]) -> None:
    compared = 0
    for split in ("mini_train", "mini_val"):
        via_nuscenes = _samples(both["nuscenes"], split)
        via_scenarionet = _samples(both["scenarionet"], split)
        # Selection differs only where the rules do. The split lists vehicle.* entries that
        # move >= 1 m away from the current position; the ScenarioNet converter takes
        # VEHICLE tracks (bicycles are CYCLIST there) that cover >= 2 m of path.
        for sid in set(via_nuscenes) - set(via_scenarionet):
            a = via_nuscenes[sid]
            assert a["target_type"] == CYCLIST or _path_length(a) < DEFAULT_MIN_DISPLACEMENT, sid
        for sid in set(via_scenarionet) - set(via_nuscenes):
            assert _max_displacement(via_scenarionet[sid]) < 1.0, sid
        common = set(via_scenarionet) & set(via_nuscenes)
        # every sample outside the overlap is explained by the rules above; the overlap
        # must still be most of the samples (agents that move between 1 and 2 m, or stop
        # and start, fall on either side of the two rules: about a fifth of them with the
        # synthetic motion fitted to the real scenes)
        assert len(common) >= 0.75 * len(set(via_scenarionet) | set(via_nuscenes))
        assert all(s["target_type"] != CYCLIST for s in via_scenarionet.values())
        for sid in sorted(common):
            a, b = via_nuscenes[sid], via_scenarionet[sid]
            for key in ("sample_token", "scene_name", "location", "timestamp", "instance_token"):
                assert a[key] == b[key], (sid, key)
            assert b["origin_yaw"] == pytest.approx(a["origin_yaw"], abs=1e-9)
            for key in (
                "target_history",
                "target_future",
                "target_history_mask",
                "target_future_mask",
            ):
                np.testing.assert_allclose(b[key], a[key], atol=1e-4, err_msg=f"{sid} {key}")
            # neighbours: the same agents with the same histories (order may differ)
            assert sorted(a["neighbor_id"]) == sorted(b["neighbor_id"]), sid
            index = {n: i for i, n in enumerate(a["neighbor_id"])}
            for j, n in enumerate(b["neighbor_id"]):
                i = index[n]
                assert a["neighbor_type"][i] == b["neighbor_type"][j]
                np.testing.assert_array_equal(
                    a["neighbor_history_mask"][i], b["neighbor_history_mask"][j]
                )
                np.testing.assert_allclose(
                    b["neighbor_history"][j], a["neighbor_history"][i], atol=1e-4
                )
            # lanes: the same lanes in the crop, the same connector flags, labels on the same lane
            assert set(a["lane_token"]) == set(b["lane_token"]), sid
            flag_a = dict(zip(a["lane_token"], a["lane_is_connector"], strict=True))
            flag_b = dict(zip(b["lane_token"], b["lane_is_connector"], strict=True))
            assert flag_a == flag_b, sid

            def lanes_without_predecessor(s: dict) -> set[str]:
                return {
                    t
                    for t, has in zip(s["lane_token"], s["lane_has_predecessor"], strict=True)
                    if not has
                }

            assert lanes_without_predecessor(a) == lanes_without_predecessor(b), sid
            label_a = [a["lane_token"][i] if i >= 0 else None for i in a["lane_label"]]
            label_b = [b["lane_token"][i] if i >= 0 else None for i in b["lane_label"]]
            assert label_a == label_b, sid
            compared += 1
    assert compared >= 100


def test_lane_geometry_and_predecessors_match_the_map(both: dict[str, Path]) -> None:
    centrelines: dict[str, dict[str, np.ndarray]] = {}
    incoming: dict[str, dict[str, list[str]]] = {}
    checked = 0
    for split in ("mini_train", "mini_val"):
        for b in list(_samples(both["scenarionet"], split).values())[::4]:
            location = b["location"]
            if location not in centrelines:
                lanes = load_location_map(both["dataroot"], location, 1.0).lanes
                centrelines[location] = {lane.token: lane.points for lane in lanes}
                data = load_map_json(map_path(both["dataroot"], location))
                incoming[location] = {
                    k: v.get("incoming", []) for k, v in data["connectivity"].items()
                }
            points = schema.to_global(
                b["lane_points"], (b["origin_x"], b["origin_y"]), b["rotation"]
            )
            for i, token in enumerate(b["lane_token"]):
                line = centrelines[location][token][None]
                distance = point_to_polyline_distance(
                    points[i][b["lane_point_mask"][i]], line, np.ones(line.shape[:2], bool)
                )
                assert distance.max() < 1e-3  # resampled 1 m poses stay on the devkit's centreline
                p = b["lane_predecessor"][i]
                if p >= 0 and b["lane_token"][p] != token:
                    assert (
                        b["lane_token"][p] in incoming[location][token]
                    )  # geometry finds a real link
                    checked += 1
    assert checked > 100


def test_drivable_areas_agree(both: dict[str, Path]) -> None:
    manifest = json.loads((both["nuscenes"] / "manifest.json").read_text())
    for location in manifest["locations"]:
        a = shapely.from_wkb((both["nuscenes"] / "maps" / f"{location}.drivable.wkb").read_bytes())
        b = shapely.from_wkb(
            (both["scenarionet"] / "maps" / f"{location}.drivable.wkb").read_bytes()
        )
        assert a.area > 1e4
        assert a.symmetric_difference(b).area < 1e-6 * a.area
