"""`trajbench synth`: synthetic nuScenes dataroots checked against the official devkit and the
rules the generator promises (timestamps, chains, split rule, behaviours, determinism)."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from trajbench.converters import synthetic
from trajbench.converters.synthetic import (
    LOCATIONS,
    MARKER_FILE,
    PREDICTION_FILE,
    TABLE_NAMES,
    SynthConfig,
    build_map,
    prediction_split_scenes,
    scene_priority,
    write_dataroot,
    writer,
)
from trajbench.converters.synthetic.traffic import _box_conflicts
from trajbench.core.errors import ConfigError

VERSION = "v1.0-trainval"
SPLITS = ("mini_train", "mini_val", "train", "train_val", "val")


# ---- helpers: read the tables as plain JSON (no devkit) --------------------------------


class Tables:
    def __init__(self, root: Path, version: str = VERSION) -> None:
        def load(name: str) -> Any:
            with open(root / version / f"{name}.json") as f:
                return json.load(f)

        self.raw = {name: load(name) for name in TABLE_NAMES}
        self.by_token = {name: {r["token"]: r for r in recs} for name, recs in self.raw.items()}
        self.category = {r["token"]: r["name"] for r in self.raw["category"]}
        with open(root / PREDICTION_FILE) as f:
            self.prediction: dict[str, list[str]] = json.load(f)

    def chain(self, instance: dict[str, Any]) -> list[dict[str, Any]]:
        anns = self.by_token["sample_annotation"]
        out = [anns[instance["first_annotation_token"]]]
        while out[-1]["next"]:
            out.append(anns[out[-1]["next"]])
        return out

    def time(self, ann: dict[str, Any]) -> float:
        return self.by_token["sample"][ann["sample_token"]]["timestamp"] / 1e6


def _yaw(ann: dict[str, Any]) -> float:
    w, _, _, z = ann["rotation"]
    return 2.0 * math.atan2(z, w)


def _track(tables: Tables, ann: dict[str, Any], direction: str, n: int) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    anns = tables.by_token["sample_annotation"]
    while ann[direction] and len(out) < n:
        ann = anns[ann[direction]]
        out.append(ann)
    return out


@pytest.fixture(scope="module")
def tables(synthetic_dataroot: Path) -> Tables:
    return Tables(synthetic_dataroot)


@pytest.fixture(scope="module")
def busy_dataroot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """20 scenes: enough traffic that every behaviour shows up."""
    return write_dataroot(tmp_path_factory.mktemp("synthetic-busy"), SynthConfig(scenes=20, seed=0))


@pytest.fixture(scope="module")
def busy(busy_dataroot: Path) -> Tables:
    return Tables(busy_dataroot)


# ---- scene names and options ------------------------------------------------------------


def test_the_first_three_scene_names_reach_all_five_prediction_splits() -> None:
    members = prediction_split_scenes()
    first = scene_priority(VERSION)[:3]
    assert first == ["scene-0061", "scene-0103", "scene-0655"]
    for split in SPLITS:
        assert set(first) & members[split], split
    mini = scene_priority("v1.0-mini")
    assert sorted(mini) == sorted(members["mini_train"] | members["mini_val"])
    assert {"mini_train", "mini_val"} <= {s for s in SPLITS if set(mini[:2]) & members[s]}


def test_all_850_trainval_names_are_used_once_in_proportion() -> None:
    names = scene_priority(VERSION)
    members = prediction_split_scenes()
    assert len(names) == len(set(names)) == 850
    assert set(names) == members["train"] | members["train_val"] | members["val"]
    first_100 = set(names[:100])
    # 200 : 500 : 150 interleaving -> about 24 / 59 / 18 of the first 100
    assert 20 <= len(first_100 & members["train_val"]) <= 28
    assert 54 <= len(first_100 & members["train"]) <= 64
    assert 14 <= len(first_100 & members["val"]) <= 22


@pytest.mark.parametrize(
    "config, message",
    [
        (SynthConfig(scenes=0), "at least 1"),
        (SynthConfig(scenes=-3), "at least 1"),
        (SynthConfig(version="v1.0-test"), "unknown version"),
        (SynthConfig(version="v1.0-mini", scenes=11), "more than the 10"),
        (SynthConfig(scenes=851), "more than the 850"),
    ],
)
def test_bad_options_raise_config_error(tmp_path: Path, config: SynthConfig, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        write_dataroot(tmp_path / "out", config)
    assert not (tmp_path / "out").exists()


def test_an_existing_dataroot_is_kept_unless_overwrite(tmp_path: Path) -> None:
    write_dataroot(tmp_path, SynthConfig(scenes=1, seed=4))
    with pytest.raises(ConfigError, match="already holds a dataroot"):
        write_dataroot(tmp_path, SynthConfig(scenes=1, seed=4))
    write_dataroot(tmp_path, SynthConfig(scenes=1, seed=4, overwrite=True))


def test_a_failed_write_leaves_no_file_behind(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The tables streamed scene by scene are atomic writes: an error in the second scene
    leaves neither a table nor a temporary file (and so no dataroot that looks complete)."""
    real = writer.simulate_scene
    calls: list[int] = []

    def fail_on_the_second(*args: Any) -> Any:
        calls.append(1)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real(*args)

    monkeypatch.setattr(writer, "simulate_scene", fail_on_the_second)
    out = tmp_path / "out"
    with pytest.raises(OSError, match="No space left on device"):
        write_dataroot(out, SynthConfig(scenes=2, seed=0, grid=2, location="singapore-onenorth"))
    assert len(calls) == 2
    assert [p for p in out.rglob("*") if not p.is_dir()] == []


def test_cli_prints_a_summary_and_reports_bad_options(tmp_path: Path) -> None:
    from trajbench.cli import _app

    runner = CliRunner()
    result = runner.invoke(_app, ["synth", str(tmp_path / "d"), "--scenes", "3", "--seed", "2"])
    assert result.exit_code == 0, result.output
    out = " ".join(result.output.split())
    assert "3 scenes" in out and "samples" in out and "annotations" in out
    for split in SPLITS:
        assert split in out
    assert out.startswith("wrote v1.0-trainval synthetic dataroot to")
    marker = json.loads((tmp_path / "d" / MARKER_FILE).read_text())
    assert (
        marker["scenes"] == 3
        and marker["seed"] == 2
        and all(marker["prediction_entries"][s] > 0 for s in SPLITS)
    )
    bad = runner.invoke(_app, ["synth", str(tmp_path / "e"), "--scenes", "0"])
    assert isinstance(bad.exception, ConfigError)
    bad = runner.invoke(_app, ["synth", str(tmp_path / "e"), "--version", "v2.0"])
    assert isinstance(bad.exception, ConfigError)


# ---- determinism ---------------------------------------------------------------------------


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_same_seed_gives_byte_identical_files_and_another_seed_differs(tmp_path: Path) -> None:
    a = _files(write_dataroot(tmp_path / "a", SynthConfig(scenes=2, seed=11)))
    b = _files(write_dataroot(tmp_path / "b", SynthConfig(scenes=2, seed=11)))
    c = _files(write_dataroot(tmp_path / "c", SynthConfig(scenes=2, seed=12)))
    assert a == b
    assert set(a) == set(c)
    differing = {name for name in a if a[name] != c[name]}
    assert {
        f"{VERSION}/sample_annotation.json",
        str(PREDICTION_FILE),
        "maps/expansion/boston-seaport.json",
    } <= differing


# ---- tables: structure and chains (plain JSON) ----------------------------------------------


def test_all_tables_and_map_files_exist(synthetic_dataroot: Path, tables: Tables) -> None:
    for name in TABLE_NAMES:
        assert (synthetic_dataroot / VERSION / f"{name}.json").is_file()
    logs = {r["token"] for r in tables.raw["log"]}
    mapped = {t for r in tables.raw["map"] for t in r["log_tokens"]}
    assert logs == mapped
    for rec in tables.raw["map"]:
        assert (synthetic_dataroot / rec["filename"]).is_file()
    locations = {r["location"] for r in tables.raw["log"]}
    assert locations == set(LOCATIONS)  # 6 scenes cycle through all four
    for loc in locations:
        assert (synthetic_dataroot / "maps" / "expansion" / f"{loc}.json").is_file()
    names = [r["name"] for r in tables.raw["scene"]]
    assert names == sorted(scene_priority(VERSION)[:6])
    assert set(tables.prediction) == set(names)


def test_chains_and_counts_are_consistent(tables: Tables) -> None:
    samples = tables.by_token["sample"]
    swept = False
    for scene in tables.raw["scene"]:
        chain = [samples[scene["first_sample_token"]]]
        while chain[-1]["next"]:
            nxt = samples[chain[-1]["next"]]
            assert nxt["prev"] == chain[-1]["token"]
            chain.append(nxt)
        assert chain[-1]["token"] == scene["last_sample_token"]
        assert len(chain) == scene["nbr_samples"] and 39 <= len(chain) <= 41
        assert all(s["scene_token"] == scene["token"] for s in chain)
        stamps = np.array([s["timestamp"] for s in chain]) / 1e6
        gaps = np.diff(stamps)
        # keyframes sit on the 2 Hz grid, a 50 ms lidar sweep off or not, within 0.5 ms
        sweeps = np.round((stamps - 0.5 * np.arange(len(stamps)) - stamps[0]) / 0.05)
        assert set(np.unique(sweeps)) <= {-2.0, -1.0, 0.0, 1.0, 2.0}
        off_grid = stamps - stamps[0] - 0.5 * np.arange(len(stamps)) - 0.05 * sweeps
        assert np.all(np.abs(off_grid) <= 0.0010001)
        assert np.all((gaps > 0.39) & (gaps < 0.61))
        assert np.ptp(off_grid) > 0.0001  # sub-millisecond jitter is there
        assert np.all(stamps[12:] - stamps[:-12] < 6.15) and np.all(stamps[4:] - stamps[:-4] < 2.15)
        swept |= bool(np.any(sweeps != 0))
    assert swept  # some keyframes are a sweep off
    seen = 0
    for inst in tables.raw["instance"]:
        chain = tables.chain(inst)
        assert chain[-1]["token"] == inst["last_annotation_token"]
        assert len(chain) == inst["nbr_annotations"]
        assert all(a["instance_token"] == inst["token"] for a in chain)
        for a, b in zip(chain[:-1], chain[1:], strict=True):
            assert b["prev"] == a["token"]
            assert samples[b["sample_token"]]["prev"] == a["sample_token"]  # consecutive keyframes
        for a in chain:
            assert len(a["translation"]) == 3 and len(a["size"]) == 3 and len(a["rotation"]) == 4
            assert abs(np.linalg.norm(a["rotation"]) - 1.0) < 1e-5
        seen += len(chain)
    assert seen == len(tables.raw["sample_annotation"])
    names = set(tables.category.values())
    assert {
        "vehicle.car",
        "vehicle.truck",
        "vehicle.bus.rigid",
        "human.pedestrian.adult",
        "vehicle.bicycle",
    } <= names


def test_prediction_entries_follow_the_documented_rule(tables: Tables) -> None:
    """Vehicle annotations with 12 next annotations, not stationary over 4 past + 12 next (< 1 m)."""
    expected: dict[str, set[str]] = defaultdict(set)
    scene_of_sample = {s["token"]: s["scene_token"] for s in tables.raw["sample"]}
    scene_name = {s["token"]: s["name"] for s in tables.raw["scene"]}
    for inst in tables.raw["instance"]:
        if not tables.category[inst["category_token"]].startswith("vehicle."):
            continue
        chain = tables.chain(inst)
        xy = np.array([a["translation"][:2] for a in chain])
        for i in range(len(chain) - 12):
            window = xy[max(0, i - 4) : i + 13]
            if np.linalg.norm(window - xy[i], axis=1).max() >= 1.0:
                name = scene_name[scene_of_sample[chain[i]["sample_token"]]]
                expected[name].add(f"{inst['token']}_{chain[i]['sample_token']}")
    for name, entries in tables.prediction.items():
        assert len(entries) == len(set(entries))
        assert set(entries) == expected.get(name, set()), name
    assert sum(len(v) for v in tables.prediction.values()) > 100


# ---- behaviours -----------------------------------------------------------------------------------


def test_scenes_show_turns_stops_lane_changes_parked_cars_and_short_histories(busy: Tables) -> None:
    ann_of = {(a["instance_token"], a["sample_token"]): a for a in busy.raw["sample_annotation"]}
    entries = [e for v in busy.prediction.values() for e in v]
    turns = stops = lane_changes = short = 0
    for entry in entries:
        inst, sample = entry.split("_")
        ann = ann_of[(inst, sample)]
        future = _track(busy, ann, "next", 12)
        past = _track(busy, ann, "prev", 4)
        assert len(future) == 12
        short += len(past) < 4
        yaws = np.unwrap([_yaw(ann)] + [_yaw(a) for a in future])
        turns += abs(yaws[-1] - yaws[0]) > math.radians(45)
        xy = np.array([ann["translation"][:2]] + [a["translation"][:2] for a in future])
        speed = np.linalg.norm(np.diff(xy, axis=0), axis=1) / 0.5
        stops += speed.min() < 0.3 and speed.max() > 3.0
        if np.ptp(yaws) < math.radians(6):  # driving straight, yet displaced sideways by a lane
            rel = xy[-1] - xy[0]
            lateral = -math.sin(yaws[0]) * rel[0] + math.cos(yaws[0]) * rel[1]
            lane_changes += 2.5 < abs(lateral) < 5.0
    assert turns >= 20 and stops >= 20 and lane_changes >= 3 and short >= 20, (
        turns,
        stops,
        lane_changes,
        short,
    )

    in_split = set(entries)
    parked = 0
    for inst in busy.raw["instance"]:
        if not busy.category[inst["category_token"]].startswith("vehicle."):
            continue
        chain = busy.chain(inst)
        xy = np.array([a["translation"][:2] for a in chain])
        if len(chain) > 12 and np.linalg.norm(xy - xy[0], axis=1).max() < 1.0:
            parked += 1
            assert not any(f"{inst['token']}_{a['sample_token']}" in in_split for a in chain)
    assert parked >= 10

    # agents enter and leave mid-scene
    scene_len = {s["token"]: s["nbr_samples"] for s in busy.raw["scene"]}
    scene_of = {s["token"]: s["scene_token"] for s in busy.raw["sample"]}
    partial = sum(
        inst["nbr_annotations"]
        < scene_len[
            scene_of[
                busy.by_token["sample_annotation"][inst["first_annotation_token"]]["sample_token"]
            ]
        ]
        for inst in busy.raw["instance"]
    )
    assert partial > len(busy.raw["instance"]) // 2


def test_moving_vehicles_drive_plausibly_and_never_overlap(busy: Tables) -> None:
    speeds, accels = [], []
    boxes: dict[str, list[tuple[float, float, float, float, float]]] = defaultdict(list)
    for inst in busy.raw["instance"]:
        if not busy.category[inst["category_token"]].startswith("vehicle."):
            continue
        chain = busy.chain(inst)
        for a in chain:
            boxes[a["sample_token"]].append(
                (*a["translation"][:2], _yaw(a), a["size"][1], a["size"][0])
            )
        if len(chain) < 3:
            continue
        t = np.array([busy.time(a) for a in chain])
        xy = np.array([a["translation"][:2] for a in chain])
        v = np.linalg.norm(np.diff(xy, axis=0), axis=1) / np.diff(t)
        speeds += v.tolist()
        accels += (np.diff(v) / np.diff(t)[1:]).tolist()
    # boxes carry annotation error (trajbench.converters.synthetic.annotation), so chord speeds and
    # their differences scatter more than the driving does; real nuScenes-mini targets:
    # 90th percentile of |acceleration| 2.7 m/s^2 (converters/synthetic/real_motion_stats.json)
    assert max(speeds) < 25.0
    assert np.percentile(np.abs(accels), 99) < 6.0
    overlaps = 0
    for items in boxes.values():
        b = np.array(items)
        xy, yaw, length, width = b[None, :, :2], b[None, :, 2], b[:, 3], b[:, 4]
        overlaps += int(
            _box_conflicts(xy, yaw, length, width, np.ones(yaw.shape, bool), margin=0.0).sum()
        )
    assert overlaps == 0


# ---- the official devkit --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def nusc(synthetic_dataroot: Path) -> Any:
    nuscenes = pytest.importorskip("nuscenes")
    return nuscenes.NuScenes(VERSION, str(synthetic_dataroot), verbose=False)


def test_devkit_loads_and_predict_helper_gives_12_point_futures(
    nusc: Any, synthetic_dataroot: Path
) -> None:
    from nuscenes.eval.prediction.splits import get_prediction_challenge_split
    from nuscenes.prediction import PredictHelper

    helper = PredictHelper(nusc)
    short_past = 0
    for split in SPLITS:
        entries = get_prediction_challenge_split(split, dataroot=str(synthetic_dataroot))
        assert entries, split
        for entry in entries[::7]:
            inst, sample = entry.split("_")
            future = helper.get_future_for_agent(inst, sample, seconds=6, in_agent_frame=True)
            past = helper.get_past_for_agent(inst, sample, seconds=2, in_agent_frame=True)
            assert future.shape == (12, 2)
            assert past.shape[0] <= 4
            short_past += past.shape[0] < 4
            assert nusc.get("category", nusc.get("instance", inst)["category_token"])[
                "name"
            ].startswith("vehicle.")
    assert short_past > 0
    assert len(nusc.scene) == 6 and len(nusc.sample) == sum(s["nbr_samples"] for s in nusc.scene)


def test_devkit_map_loads_and_lanes_discretise_onto_the_intended_centrelines(
    synthetic_dataroot: Path, tables: Tables
) -> None:
    pytest.importorskip("nuscenes")
    import shapely
    from nuscenes.map_expansion.map_api import NuScenesMap
    from shapely.geometry import LineString
    from shapely.ops import unary_union

    for location in ("boston-seaport", "singapore-onenorth"):
        nmap = NuScenesMap(str(synthetic_dataroot), location)
        ours = build_map(location, seed=0)
        tokens = [lane.token for lane in ours.lanes]
        assert {r["token"] for r in nmap.lane} | {r["token"] for r in nmap.lane_connector} == set(
            tokens
        )
        shapes = {a["shape"] for arcs in nmap.arcline_path_3.values() for a in arcs}
        assert shapes <= {"LSL", "LSR", "RSL", "RSR", "LRL", "RLR"}
        arcs = [
            a
            for arcs in nmap.arcline_path_3.values()
            for a in arcs
            if a["radius"] != synthetic.STRAIGHT_RADIUS
        ]
        assert len(arcs) > 100 and all(
            a["segment_length"][0] + a["segment_length"][2] > 0 for a in arcs
        )
        discretised = nmap.discretize_lanes(tokens, 1.0)
        drivable = unary_union(
            [nmap.extract_polygon(p) for r in nmap.drivable_area for p in r["polygon_tokens"]]
        )
        for lane in ours.lanes:
            pts = np.array(discretised[lane.token])[:, :2]
            assert len(pts) >= 2
            # on our centreline (to its 0.5 m chords) and ending where it should
            assert shapely.distance(shapely.points(pts), LineString(lane.xy)).max() < 0.01
            assert np.linalg.norm(pts[-1] - lane.xy[-1]) < 1e-3
            layer = "lane_connector" if lane.is_connector else "lane"
            polygon = nmap.extract_polygon(nmap.get(layer, lane.token)["polygon_token"])
            assert polygon.is_valid
            assert polygon.difference(drivable).area < 1e-3 * polygon.area
            for nxt in nmap.get_outgoing_lane_ids(lane.token):
                assert np.linalg.norm(np.array(discretised[nxt])[0, :2] - pts[-1]) < 1e-3
        connectors = [ln for ln in ours.lanes if ln.is_connector]
        assert {ln.turn for ln in connectors} == {"straight", "left", "right"}
        lanes_per_direction = {len(road.fwd) for road in ours.roads}
        assert min(lanes_per_direction) >= 2
        if location == "boston-seaport":  # scene-0061 is there: its split vehicles are on the road
            ann_of = {
                (a["instance_token"], a["sample_token"]): a for a in tables.raw["sample_annotation"]
            }
            points = [
                ann_of[(e.split("_")[0], e.split("_")[1])]["translation"][:2]
                for e in tables.prediction["scene-0061"]
            ]
            assert (
                points
                and shapely.contains_xy(
                    drivable.buffer(0.5), np.array(points)[:, 0], np.array(points)[:, 1]
                ).all()
            )
