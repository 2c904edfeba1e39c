"""ScenarioNet converter: real nuScenes-mini scenes, safe unpickling, Waymo-style files, splits."""

from __future__ import annotations

import json
import os
import pickle
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import shapely
from scenarionet_fixtures import nuscenes_like, waymo_like, write_scenarios

from trajbench import schema
from trajbench.converters.common import ConvertConfig
from trajbench.converters.scenarionet import (
    DEFAULT_MIN_DISPLACEMENT,
    assign_splits,
    convert_scenarionet,
    fill_rings_even_odd,
    geometric_predecessors,
    load_pickle,
)
from trajbench.core.errors import ConfigError, DataError

# Samples of the eight real scenes with the default rules (vehicles, not the ego, full
# 6 s future, >= 2 m of path over history + future), per scene and in total.
REAL_COUNTS = {
    "scene-0061": 52,
    "scene-0553": 190,
    "scene-0655": 36,
    "scene-0757": 85,
    "scene-0796": 170,
    "scene-1077": 189,
    "scene-1094": 119,
    "scene-1100": 137,
}
REAL_TOTAL = 978


# ----------------------------------------------------------------------------- real data


@pytest.fixture(scope="module")
def real(shared_data: Callable[[str], Path]) -> Path:
    """The eight real ScenarioNet scenes (../shared/data; fails in CI when missing)."""
    return shared_data("scenarionet-nuscenes-mini")


@pytest.fixture(scope="module")
def real_out(real: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("real")
    convert_scenarionet(real, out, ConvertConfig(), progress=False)
    return out


def test_real_scenes_exact_sample_count(real_out: Path) -> None:
    manifest = schema.read_manifest(real_out)
    assert manifest["splits"] == {"mini_train": {"samples": REAL_TOTAL, "shards": 1}}
    assert manifest["data_source"] == "real nuScenes v1.0-mini via ScenarioNet"
    assert manifest["selection"]["min_displacement_m"] == DEFAULT_MIN_DISPLACEMENT
    assert manifest["scenarionet"]["lane_predecessors"] == ["geometry"]
    table = schema.read_split(real_out, "mini_train")
    scenes = table["scene_name"].to_pylist()
    assert {s: scenes.count(s) for s in sorted(set(scenes))} == REAL_COUNTS
    assert "ego" not in set(table["instance_token"].to_pylist())
    assert len(set(table["sample_id"].to_pylist())) == REAL_TOTAL
    for location in manifest["locations"]:
        assert (real_out / "maps" / f"{location}.drivable.wkb").is_file()


def test_real_target_future_matches_the_raw_pickle(real: Path, real_out: Path) -> None:
    table = schema.read_split(real_out, "mini_train")
    samples = list(schema.iter_samples(table))
    sample = next(
        s for s in samples if s["scene_name"] == "scene-0553" and s["target_history_mask"].all()
    )
    raw = load_pickle(real / "sd_nuscenes_v1.0-mini_scene-0553.pkl")
    step = int(sample["sample_token"].rsplit("step", 1)[1])
    state = raw["tracks"][sample["instance_token"]]["state"]
    origin = (sample["origin_x"], sample["origin_y"])
    future = schema.to_global(sample["target_future"], origin, sample["rotation"])
    np.testing.assert_allclose(future, state["position"][step + 5 : step + 61 : 5, :2], atol=1e-3)
    history = schema.to_global(sample["target_history"], origin, sample["rotation"])
    np.testing.assert_allclose(history, state["position"][step - 20 : step + 1 : 5, :2], atol=1e-3)
    assert sample["origin_yaw"] == pytest.approx(float(state["heading"][step]))
    assert raw["tracks"][sample["instance_token"]]["type"] == "VEHICLE"


def test_real_lanes_connectors_and_drivable_area(real_out: Path) -> None:
    samples = list(schema.iter_samples(schema.read_split(real_out, "mini_train")))
    connectors = np.concatenate([s["lane_is_connector"] for s in samples])
    assert 0.3 < connectors.mean() < 0.7  # nuScenes: lanes and connectors alternate
    has_pred = np.concatenate([s["lane_has_predecessor"] for s in samples])
    assert has_pred.mean() > 0.9  # geometry recovers the chains
    drivable = {
        loc: shapely.from_wkb((real_out / "maps" / f"{loc}.drivable.wkb").read_bytes())
        for loc in {s["location"] for s in samples}
    }
    for area in drivable.values():
        shapely.prepare(area)
    inside = [
        shapely.contains_xy(drivable[s["location"]], s["origin_x"], s["origin_y"]) for s in samples
    ]
    assert np.mean(inside) > 0.95


# ----------------------------------------------------------------------------- safety


class _Exploit:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, (f"touch {self.marker}",))


def test_malicious_pickle_is_refused_and_never_runs(tmp_path: Path) -> None:
    marker = tmp_path / "PWNED"
    folder = tmp_path / "scenarios"
    folder.mkdir()
    bad = folder / "sd_evil.pkl"
    bad.write_bytes(pickle.dumps({"id": "x", "tracks": _Exploit(marker)}))
    with pytest.raises(
        DataError, match=r"sd_evil\.pkl: refused to load global (posix|os|nt)\.system"
    ):
        load_pickle(bad)
    assert not marker.exists()
    with pytest.raises(DataError, match="refused to load global"):
        convert_scenarionet(folder, tmp_path / "out", ConvertConfig(), progress=False)
    assert not marker.exists()
    assert not list((tmp_path).rglob("*.parquet"))


def test_restricted_unpickler_refuses_eval_but_loads_numpy_and_defaultdict(tmp_path: Path) -> None:
    from collections import defaultdict

    evil = tmp_path / "eval.pkl"
    evil.write_bytes(b"cbuiltins\neval\n(S'1+1'\ntR.")
    with pytest.raises(DataError, match=r"builtins\.eval"):
        load_pickle(evil)
    good = tmp_path / "good.pkl"
    value = {
        "a": np.arange(3.0),
        "b": defaultdict(list, {"k": [1]}),
        "c": np.float32(1.5),
        "d": {1, 2},
    }
    good.write_bytes(pickle.dumps(value, protocol=2))
    loaded = load_pickle(good)
    np.testing.assert_array_equal(loaded["a"], [0.0, 1.0, 2.0])
    assert loaded["b"]["k"] == [1] and loaded["c"] == np.float32(1.5) and loaded["d"] == {1, 2}
    broken = tmp_path / "broken.pkl"
    broken.write_bytes(pickle.dumps(value)[:20])
    with pytest.raises(DataError, match="broken.pkl: not a readable pickle"):
        load_pickle(broken)


# ----------------------------------------------------------------------------- synthetic scenarios


# keyframe steps 0, 5, ..., 140 have a full 6 s future in 201 steps
PER_SCENE = len(range(0, 201 - 60, 5))


def test_selection_rules_parked_and_ego(tmp_path: Path) -> None:
    folder = write_scenarios(
        tmp_path / "src", [nuscenes_like("scene-0061"), nuscenes_like("scene-0553")]
    )
    out = tmp_path / "out"
    manifest = convert_scenarionet(folder, out, ConvertConfig(), progress=False)
    assert manifest["splits"]["mini_train"]["samples"] == 2 * PER_SCENE  # the moving car only
    assert manifest["data_source"] == "synthetic nuScenes-format dataroot via ScenarioNet"
    samples = list(schema.iter_samples(schema.read_split(out, "mini_train")))
    assert {s["instance_token"] for s in samples} == {"car"}
    first = next(s for s in samples if s["sample_token"] == "scene-0061-step000")
    assert first["sample_id"] == "car_scene-0061-step000" and first["timestamp"] == 0
    assert first["target_history_mask"].tolist() == [False, False, False, False, True]
    later = next(s for s in samples if s["sample_token"] == "scene-0061-step070")
    assert later["timestamp"] == 7_000_000 and later["target_history_mask"].all()
    # agent frame: heading +x -> +y; 8 m/s = 4 m per keyframe
    np.testing.assert_allclose(later["target_future"][:, 1], 4.0 * np.arange(1, 13), atol=1e-4)
    np.testing.assert_allclose(later["target_history"][:, 1], 4.0 * np.arange(-4, 1), atol=1e-4)
    assert sorted(later["neighbor_id"]) == ["parked", "walker"]  # no ego, no cone
    # lane-b starts where lane-a ends: its first segment's predecessor is lane-a's last
    tokens = later["lane_token"]
    first_b = next(
        i for i, tok in enumerate(tokens) if tok == "lane-b" and later["lane_points"][i, 0, 1] > 0
    )
    assert (
        later["lane_is_connector"][first_b]
        and not later["lane_is_connector"][tokens.index("lane-a")]
    )
    assert tokens[later["lane_predecessor"][first_b]] == "lane-a"
    drivable = shapely.from_wkb((out / "maps" / "test-town.drivable.wkb").read_bytes())
    assert drivable.area == pytest.approx(320 * 24)
    assert manifest["scenarionet"]["dropped_agent_types"] == {"TRAFFIC_CONE": 2}

    with_ego = convert_scenarionet(
        folder, tmp_path / "ego", ConvertConfig(), progress=False, include_sdc=True
    )
    assert with_ego["splits"]["mini_train"]["samples"] == 4 * PER_SCENE
    strict = convert_scenarionet(
        folder, tmp_path / "strict", ConvertConfig(), progress=False, min_displacement=0.0
    )
    assert strict["splits"]["mini_train"]["samples"] == 4 * PER_SCENE  # the parked car too
    with pytest.raises(ConfigError, match="other settings"):  # same folder, other rules
        convert_scenarionet(folder, out, ConvertConfig(), progress=False, min_displacement=5.0)


def test_seeded_split_and_split_filter(tmp_path: Path) -> None:
    names = [f"scene-{i:04d}" for i in (61, 553, 655, 757)]
    folder = write_scenarios(tmp_path / "src", [nuscenes_like(n) for n in names])
    manifest = convert_scenarionet(
        folder,
        tmp_path / "out",
        ConvertConfig(scenes_per_shard=2),
        split_mode="seeded",
        val_fraction=0.25,
        split_seed=3,
        progress=False,
    )
    assert manifest["splits"] == {
        "train": {"samples": 3 * PER_SCENE, "shards": 2},
        "val": {"samples": PER_SCENE, "shards": 1},
    }
    expected, _ = assign_splits(names, ["nuscenesv1.0-mini"], "seeded", 0.25, 3)
    assert manifest["split"]["scenes"] == expected
    parallel = convert_scenarionet(
        folder,
        tmp_path / "parallel",
        ConvertConfig(scenes_per_shard=1, workers=2),
        split_mode="seeded",
        val_fraction=0.25,
        split_seed=3,
        progress=False,
    )
    assert {k: v["samples"] for k, v in parallel["splits"].items()} == {
        "train": 3 * PER_SCENE,
        "val": PER_SCENE,
    }
    one = schema.read_split(tmp_path / "out", "train").sort_by("sample_id")
    two = schema.read_split(tmp_path / "parallel", "train").sort_by("sample_id")
    assert one.equals(two)
    only_val = convert_scenarionet(
        folder,
        tmp_path / "val",
        ConvertConfig(),
        split_mode="seeded",
        val_fraction=0.25,
        split_seed=3,
        progress=False,
        splits=["val"],
    )
    assert set(only_val["splits"]) == {"val"}
    with pytest.raises(ConfigError, match="not produced"):
        convert_scenarionet(folder, tmp_path / "x", ConvertConfig(), progress=False, splits=["val"])


def test_assign_splits_rules() -> None:
    mini, info = assign_splits(["scene-0061", "scene-0103"], ["nuscenesv1.0-mini"])
    assert mini == {"scene-0061": "mini_train", "scene-0103": "mini_val"}
    assert info["mode"] == "official nuScenes prediction split"
    splits = json.loads(
        (Path(__file__).parents[1] / "converters" / "nuscenes_scene_splits.json").read_text()
    )
    train = splits["scenes"]["train"]
    trainval, _ = assign_splits(
        [train[0], train[-1], splits["scenes"]["val"][0]], ["nuscenesv1.0-trainval"]
    )
    assert sorted(trainval.values()) == ["train", "train_val", "val"]
    assert trainval[train[0]] == "train_val" and trainval[train[-1]] == "train"
    with pytest.raises(DataError, match="not nuScenes scenes"):
        assign_splits(["scene-0061", "my-scene"], ["x"])
    with pytest.raises(DataError, match="not nuScenes scenes"):
        assign_splits(["a", "b"], ["x"], "official")
    other = [f"waymo-{i}" for i in range(20)]
    seeded, info = assign_splits(other, ["v1"], "auto", 0.25, 7)
    assert info["mode"] == "seeded scene split" and sum(v == "val" for v in seeded.values()) == 5
    assert seeded == assign_splits(list(reversed(other)), ["v1"], "seeded", 0.25, 7)[0]
    assert seeded != assign_splits(other, ["v1"], "seeded", 0.25, 8)[0]
    with pytest.raises(ConfigError, match="at least 2 scenes"):
        assign_splits(["a"], ["v1"], "seeded")
    with pytest.raises(ConfigError, match="val fraction"):
        assign_splits(["a", "b"], ["v1"], "seeded", 1.0)
    with pytest.raises(ConfigError, match="split mode"):
        assign_splits(["a", "b"], ["v1"], "random")


def test_waymo_flavoured_scenarios(tmp_path: Path) -> None:
    folder = write_scenarios(
        tmp_path / "src", [waymo_like("a1"), waymo_like("b2"), waymo_like("c3")]
    )
    out = tmp_path / "out"
    manifest = convert_scenarionet(folder, out, ConvertConfig(), progress=False, val_fraction=0.34)
    # keyframes 0..30 have a full future in 91 steps; the sdc "7" is left out;
    # "8" is valid from step 10, so keyframes 10..30
    per_scene = len(range(10, 31, 5))
    assert sum(s["samples"] for s in manifest["splits"].values()) == 3 * per_scene
    assert manifest["split"]["mode"] == "seeded scene split" and set(manifest["splits"]) == {
        "train",
        "val",
    }
    assert manifest["data_source"] == "ScenarioNet waymo"
    assert manifest["scenarionet"]["lane_predecessors"] == ["entry_lanes"]
    assert manifest["scenarionet"]["drivable_area_methods"] == {
        f"waymo-{n}": ["buffered centrelines"] for n in ("a1", "b2", "c3")
    }
    assert manifest["scenarionet"]["dropped_agent_types"] == {"SOMETHING_NEW": 3, "TYPE_OTHER": 3}
    split = sorted(manifest["splits"])[0]
    samples = list(schema.iter_samples(schema.read_split(out, split)))
    sample = next(s for s in samples if s["sample_token"].endswith("step020"))
    assert sample["instance_token"] == "8"
    assert sample["target_history_mask"].tolist() == [False, False, True, True, True]
    np.testing.assert_allclose(sample["target_future"][:, 1], 6.0 * np.arange(1, 13), atol=1e-3)
    assert sorted(sample["neighbor_id"]) == ["9"]  # no sdc, no unknown types
    assert set(sample["lane_token"]) <= {"101", "102"}  # bike lane left out
    tokens = sample["lane_token"]
    first_102 = min(
        (i for i, t in enumerate(tokens) if t == "102"),
        key=lambda i: sample["lane_points"][i, 0, 1],
    )
    assert tokens[sample["lane_predecessor"][first_102]] == "101"
    assert sample["lane_is_connector"][first_102]  # interpolating
    drivable = shapely.from_wkb((out / "maps" / "waymo-a1.drivable.wkb").read_bytes())
    assert drivable.contains(shapely.Point(1.7, 50.0)) and not drivable.contains(
        shapely.Point(1.9, 50.0)
    )
    assert drivable.contains(shapely.Point(1.7, 150.0))  # lane 102: the default half width 1.75 m
    for path in out.rglob("*.parquet"):
        assert pq.ParquetFile(path).metadata.num_rows > 0


def test_summary_files_locate_scenarios(tmp_path: Path) -> None:
    folder = tmp_path / "merged"
    write_scenarios(folder / "part0", [nuscenes_like("scene-0061")])
    write_scenarios(folder / "part1", [nuscenes_like("scene-0553")])
    summary = {"sd_scene-0061.pkl": {"id": "scene-0061"}, "sd_scene-0553.pkl": {"id": "scene-0553"}}
    (folder / "dataset_summary.pkl").write_bytes(pickle.dumps(summary))
    (folder / "dataset_mapping.pkl").write_bytes(
        pickle.dumps({"sd_scene-0061.pkl": "part0", "sd_scene-0553.pkl": "part1"})
    )
    manifest = convert_scenarionet(folder, tmp_path / "out", ConvertConfig(), progress=False)
    assert manifest["splits"]["mini_train"]["samples"] == 2 * PER_SCENE
    (folder / "part1" / "sd_scene-0553.pkl").unlink()
    with pytest.raises(DataError, match="sd_scene-0553.pkl, but .* does not exist"):
        convert_scenarionet(folder, tmp_path / "out2", ConvertConfig(), progress=False)


def test_bad_scenarios_name_the_file(tmp_path: Path) -> None:
    scenario = nuscenes_like("scene-0061")
    scenario["tracks"]["car"]["state"]["position"] = scenario["tracks"]["car"]["state"]["position"][
        :10
    ]
    folder = write_scenarios(tmp_path / "src", [scenario])
    with pytest.raises(DataError, match=r"sd_scene-0061\.pkl: track car: position has 10 steps"):
        convert_scenarionet(folder, tmp_path / "out", ConvertConfig(), progress=False)
    slow = nuscenes_like("scene-0553")
    slow["metadata"]["sample_rate"] = 0.5
    folder = write_scenarios(tmp_path / "src2", [slow])
    with pytest.raises(DataError, match="10 Hz"):
        convert_scenarionet(folder, tmp_path / "out2", ConvertConfig(), progress=False)
    assert not (tmp_path / "out2").exists()  # refused before anything was written
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no ScenarioNet scenario pickles"):
        convert_scenarionet(tmp_path / "empty", tmp_path / "out3", ConvertConfig(), progress=False)


# ----------------------------------------------------------------------------- geometry


def test_geometric_predecessors_need_contact_and_direction() -> None:
    a = np.stack([np.arange(0.0, 11.0), np.zeros(11)], axis=1)
    b = a + [10.3, 0.0]  # starts 0.3 m after a's end, same direction
    c = a[::-1] + [20.0, 0.0]  # starts at a's end but drives back
    d = np.stack([10.0 + np.arange(11.0) * 0.6, np.arange(11.0) * 0.8], axis=1)  # 53 deg turn
    e = a + [11.0, 0.0]  # 1 m gap
    found = geometric_predecessors([("a", a), ("b", b), ("c", c), ("d", d), ("e", e)])
    assert found == {"a": [], "b": ["a"], "c": [], "d": [], "e": []}
    f = np.stack([10.0 + np.arange(11.0) * 0.8, np.arange(11.0) * 0.6], axis=1)  # 37 deg: kept
    assert geometric_predecessors([("a", a), ("f", f)])["f"] == ["a"]


def test_even_odd_fill_keeps_holes_and_islands() -> None:
    def square(h: float) -> np.ndarray:
        return np.array([[-h, -h], [h, -h], [h, h], [-h, h], [-h, -h]])

    area = fill_rings_even_odd([square(10), square(5), square(2)])
    assert area.area == pytest.approx(400 - 100 + 16)
    assert area.contains(shapely.Point(7, 0)) and not area.contains(shapely.Point(3, 0))
    assert area.contains(shapely.Point(0, 0))


def test_seeded_split_with_selection_split_is_scene_disjoint() -> None:
    names = [f"scene-{i:04d}" for i in range(8)]
    two, _ = assign_splits(names, ["x"], "seeded", 0.25, 0)
    three, info = assign_splits(names, ["x"], "seeded", 0.25, 0, select_fraction=0.125)
    assert info["selection_split"] == "train_val"
    by_split = {s: sorted(n for n, v in three.items() if v == s) for s in set(three.values())}
    assert {s: len(v) for s, v in by_split.items()} == {"train": 5, "train_val": 1, "val": 2}
    # val does not move when a selection split is added; train_val comes out of train
    assert by_split["val"] == sorted(n for n, v in two.items() if v == "val")
    assert all(two[n] == "train" for n in by_split["train_val"])
    with pytest.raises(ConfigError, match="at least 3 scenes"):
        assign_splits(names[:2], ["x"], "seeded", 0.25, 0, select_fraction=0.2)
    with pytest.raises(ConfigError, match="leave no training scene"):
        assign_splits(names[:4], ["x"], "seeded", 0.5, 0, select_fraction=0.5)
    with pytest.raises(ConfigError, match="select fraction"):
        assign_splits(names, ["x"], "seeded", 0.25, 0, select_fraction=float("nan"))
