"""`trajbench convert` on synthetic nuScenes dataroots, end to end through the CLI.

Manifest counts equal the split sizes, reruns skip finished shards, a deleted shard is
rebuilt byte for byte, ``--workers 2`` writes the same shards as ``--workers 1``; plus
the frame option, the mini version, lanes, neighbours and the drivable area.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import shapely

from trajbench import schema
from trajbench.cli import app
from trajbench.converters.nuscenes import (
    SYNTHETIC_MARKER,
    agent_type_of_category,
    follow_chain,
    official_split_scenes,
    resolve_splits,
)
from trajbench.converters.synthetic import MARKER_FILE, SynthConfig, write_dataroot
from trajbench.core.errors import ConfigError
from trajbench.schema.manifest import Manifest

TRAINVAL_SPLITS = ("train", "train_val", "val")


def run_cli(*args: str | Path, monkeypatch: pytest.MonkeyPatch) -> int:
    """Run `trajbench ...` in-process; returns the exit code."""
    monkeypatch.setattr(sys, "argv", ["trajbench", *map(str, args)])
    try:
        app()
    except SystemExit as done:
        return int(done.code or 0)
    return 0


def split_sizes(dataroot: Path, splits: tuple[str, ...]) -> dict[str, int]:
    """Entries of each split, counted from the split file and the official scene lists."""
    prediction = json.loads(
        (dataroot / "maps" / "prediction" / "prediction_scenes.json").read_text()
    )
    return {
        s: sum(len(prediction.get(name, [])) for name in official_split_scenes(s)) for s in splits
    }


def shard_bytes(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.glob("*/shard-*.parquet"))}


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataroot(
        tmp_path_factory.mktemp("synthetic-trainval"), SynthConfig(scenes=4, seed=1)
    )


@pytest.fixture(scope="module")
def converted(dataroot: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("converted") / "shards"
    with pytest.MonkeyPatch.context() as monkeypatch:
        code = run_cli(
            "convert",
            dataroot,
            "--version",
            "v1.0-trainval",
            "--split",
            "all",
            "--out",
            out,
            "--scenes-per-shard",
            "1",
            "--workers",
            "1",
            "--no-progress",
            monkeypatch=monkeypatch,
        )
    assert code == 0
    return out


def test_manifest_counts_match_the_split_sizes(dataroot: Path, converted: Path) -> None:
    manifest = json.loads((converted / "manifest.json").read_text())
    expected = split_sizes(dataroot, TRAINVAL_SPLITS)
    assert {s: v["samples"] for s, v in manifest["splits"].items()} == expected
    marker = json.loads((dataroot / MARKER_FILE).read_text())
    assert {s: marker["prediction_entries"][s] for s in TRAINVAL_SPLITS} == expected
    for split in TRAINVAL_SPLITS:
        assert schema.read_split(converted, split).num_rows == expected[split]
        assert manifest["splits"][split]["shards"] == len(
            list((converted / split).glob("shard-*.parquet"))
        )
    assert manifest["schema_version"] == schema.SCHEMA_VERSION
    assert manifest["source"] == "nuscenes"
    assert manifest["data_source"] == "synthetic nuScenes-format dataroot"
    assert manifest["config"]["frame"] == "agent" and manifest["config"]["lane_resolution"] == 1.0
    assert len(manifest["fingerprint"]) == 64
    typed = Manifest.read(converted)  # the one reader gives back what the one writer wrote
    assert typed.to_json() == manifest and typed.sample_counts() == expected
    assert (typed.nuscenes_version, typed.source) == ("v1.0-trainval", "nuscenes")
    assert set(typed.extra) == {"category_map", "scenes", "scenes_outside_version"}


def test_the_synthetic_marker_is_the_generators() -> None:
    assert SYNTHETIC_MARKER == MARKER_FILE


def test_rows_are_valid_and_in_the_agent_frame(converted: Path) -> None:
    rows = list(schema.iter_samples(schema.read_split(converted, "train")))
    points = schema.lane_segment_points_of(schema.read_split(converted, "train"))
    moving_forward = 0
    for row in rows:
        schema.validate_row(row, points, "test")
        assert row["frame"] == "agent" and row["source"] == "nuscenes"
        assert row["sample_id"] == f"{row['instance_token']}_{row['sample_token']}"
        np.testing.assert_allclose(row["target_history"][-1], 0.0, atol=1e-6)
        assert row["rotation"] == pytest.approx(np.pi / 2 - row["origin_yaw"])
        assert row["target_type"] != schema.AGENT_TYPES["pedestrian"]  # split entries are vehicle.*
        assert row["target_future_mask"].all()  # split entries have 6 s of future
        moving_forward += row["target_future"][-1, 1] > abs(row["target_future"][-1, 0])
        assert row["lane_count"] > 0 and row["neighbor_count"] >= 0
        assert set(row["neighbor_type"].tolist()) <= set(schema.AGENT_TYPES.values())
        assert row["instance_token"] not in row["neighbor_id"]
        labels = row["lane_label"]
        assert ((labels >= -1) & (labels < row["lane_count"])).all()
    assert moving_forward > 0.8 * len(rows)  # heading is +y: vehicles mostly drive up


def test_lane_predecessors_chain_end_to_start(converted: Path) -> None:
    linked = 0
    for row in schema.iter_samples(schema.read_split(converted, "val")):
        for k, pred in enumerate(row["lane_predecessor"].tolist()):
            assert row["lane_has_predecessor"][k] or pred == -1
            if pred < 0:
                continue
            end = row["lane_points"][pred][row["lane_point_mask"][pred]][-1]
            start = row["lane_points"][k][0]
            assert np.linalg.norm(end - start) < 0.5
            linked += 1
    assert linked > 0


def test_drivable_area_holds_the_targets(converted: Path) -> None:
    table = schema.read_split(converted, "train")
    locations = set(table.column("location").to_pylist())
    for location in locations:
        area = shapely.from_wkb((converted / "maps" / f"{location}.drivable.wkb").read_bytes())
        assert area.area > 0
        ox = [
            x
            for x, loc in zip(
                table.column("origin_x").to_pylist(),
                table.column("location").to_pylist(),
                strict=True,
            )
            if loc == location
        ]
        oy = [
            y
            for y, loc in zip(
                table.column("origin_y").to_pylist(),
                table.column("location").to_pylist(),
                strict=True,
            )
            if loc == location
        ]
        inside = shapely.contains_xy(area, np.array(ox), np.array(oy))
        assert inside.mean() > 0.95


def test_rerun_skips_and_a_deleted_shard_is_rebuilt_identically(
    dataroot: Path, converted: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    before = shard_bytes(converted)
    stamps = {p: p.stat().st_mtime_ns for p in converted.glob("*/shard-*.parquet")}
    args = (
        "convert",
        dataroot,
        "--split",
        "all",
        "--out",
        converted,
        "--scenes-per-shard",
        "1",
        "--no-progress",
    )
    assert run_cli(*args, monkeypatch=monkeypatch) == 0
    assert {p: p.stat().st_mtime_ns for p in converted.glob("*/shard-*.parquet")} == stamps
    victim = sorted(converted.glob("train/shard-*.parquet"))[-1]
    victim.unlink()
    assert run_cli(*args, monkeypatch=monkeypatch) == 0
    assert victim.exists()
    assert shard_bytes(converted) == before
    others = {p: t for p, t in stamps.items() if p != victim}
    assert {p: p.stat().st_mtime_ns for p in others} == others


def test_rerun_with_other_settings_is_refused(
    dataroot: Path,
    converted: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    code = run_cli(
        "convert",
        dataroot,
        "--split",
        "all",
        "--out",
        converted,
        "--lane-resolution",
        "0.5",
        "--no-progress",
        monkeypatch=monkeypatch,
    )
    assert code == 2
    assert "other settings" in capsys.readouterr().err


def test_two_workers_write_the_same_shards(
    dataroot: Path, converted: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "parallel"
    code = run_cli(
        "convert",
        dataroot,
        "--split",
        "all",
        "--out",
        out,
        "--scenes-per-shard",
        "1",
        "--workers",
        "2",
        "--no-progress",
        monkeypatch=monkeypatch,
    )
    assert code == 0
    assert shard_bytes(out) == shard_bytes(converted)
    assert len(shard_bytes(out)) >= 3  # more shards than workers
    manifest, reference = (json.loads((d / "manifest.json").read_text()) for d in (out, converted))
    assert manifest == reference


def test_translate_frame_only_shifts(
    dataroot: Path, converted: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "translate"
    code = run_cli(
        "convert",
        dataroot,
        "--split",
        "val",
        "--out",
        out,
        "--frame",
        "translate",
        "--no-progress",
        monkeypatch=monkeypatch,
    )
    assert code == 0
    agent = list(schema.iter_samples(schema.read_split(converted, "val")))
    shifted = list(schema.iter_samples(schema.read_split(out, "val")))
    assert [r["sample_id"] for r in agent] == [r["sample_id"] for r in shifted]
    for a, t in zip(agent, shifted, strict=True):
        assert t["frame"] == "translate" and t["rotation"] == 0.0
        origin = (a["origin_x"], a["origin_y"])
        np.testing.assert_allclose(
            schema.to_global(t["target_future"], origin, 0.0),
            schema.to_global(a["target_future"], origin, a["rotation"]),
            atol=1e-3,
        )
        assert t["neighbor_id"] == a["neighbor_id"]


def test_mini_version_and_its_splits(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write_dataroot(tmp_path / "mini", SynthConfig(scenes=3, seed=5, version="v1.0-mini"))
    out = tmp_path / "out"
    code = run_cli(
        "convert",
        root,
        "--version",
        "v1.0-mini",
        "--split",
        "all",
        "--out",
        out,
        "--lane-resolution",
        "0.5",
        "--no-progress",
        monkeypatch=monkeypatch,
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    expected = split_sizes(root, ("mini_train", "mini_val"))
    assert {s: v["samples"] for s, v in summary["splits"].items()} == expected
    row = next(iter(schema.iter_samples(schema.read_split(out, "mini_val"))))
    assert row["location"] in json.loads((out / "manifest.json").read_text())["locations"]
    # 0.5 m centreline resolution: consecutive points are at most 0.5 m apart
    valid = row["lane_point_mask"][:, 1:] & row["lane_point_mask"][:, :-1]
    gaps = np.linalg.norm(np.diff(row["lane_points"], axis=1), axis=-1)[valid]
    assert gaps.max() <= 0.5 + 1e-3


def test_a_split_partly_outside_the_version_keeps_its_scenes_here(
    dataroot: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "mini-of-trainval"
    code = run_cli(
        "convert",
        dataroot,
        "--split",
        "mini_train",
        "--out",
        out,
        "--no-progress",
        monkeypatch=monkeypatch,
    )
    assert code == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert (
        manifest["splits"]["mini_train"]["samples"]
        == split_sizes(dataroot, ("mini_train",))["mini_train"]
    )
    assert pq.ParquetFile(next((out / "mini_train").glob("*.parquet"))).metadata.num_rows > 0


def test_category_mapping() -> None:
    assert agent_type_of_category("vehicle.car") == schema.AGENT_TYPES["vehicle"]
    assert agent_type_of_category("vehicle.bus.bendy") == schema.AGENT_TYPES["vehicle"]
    assert agent_type_of_category("vehicle.bicycle") == schema.AGENT_TYPES["cyclist"]
    assert agent_type_of_category("vehicle.motorcycle") == schema.AGENT_TYPES["cyclist"]
    assert agent_type_of_category("human.pedestrian.child") == schema.AGENT_TYPES["pedestrian"]
    assert agent_type_of_category("movable_object.barrier") == -1
    assert agent_type_of_category("animal") == -1


def test_split_names() -> None:
    assert resolve_splits(["all"], "v1.0-trainval") == TRAINVAL_SPLITS
    assert resolve_splits(["all"], "v1.0-mini") == ("mini_train", "mini_val")
    assert resolve_splits(["val", "val", "train"], "v1.0-trainval") == ("val", "train")
    with pytest.raises(ConfigError, match="unknown split 'test'"):
        resolve_splits(["test"], "v1.0-trainval")
    train, train_val = official_split_scenes("train"), official_split_scenes("train_val")
    assert len(train_val) == 200 and len(train) == 500 and not set(train) & set(train_val)
    assert len(official_split_scenes("val")) == 150


def test_follow_chain_applies_the_devkit_window() -> None:
    # one chain 0 <- 1 <- ... <- 6 (prev pointers), times in microseconds
    times = np.array([0, 500_000, 1_000_000, 1_500_000, 2_140_000, 2_200_000, 2_600_000])
    prev = np.array([-1, 0, 1, 2, 3, 4, 5])
    # from record 6 (t = 2.6 s): dt = 0.4, 0.46, 1.1, 1.6 -> four kept, the walk stops
    np.testing.assert_array_equal(follow_chain(np.array([6]), prev, times, 2.0), [[5, 4, 3, 2]])
    # from record 4 (t = 2.14 s): dt = 0.64, 1.14, 1.64, 2.14 -> four kept
    np.testing.assert_array_equal(follow_chain(np.array([4]), prev, times, 2.0), [[3, 2, 1, 0]])
    # gaps: chain 2 <- 1 <- 0; from t = 2.5 s, a record at 0.5 s (dt 2.0) is kept, one at 0.1 s is not
    chain = np.array([-1, 0, 1])
    np.testing.assert_array_equal(
        follow_chain(np.array([2]), chain, np.array([0, 500_000, 2_500_000]), 2.0),
        [[1, -1, -1, -1]],
    )
    np.testing.assert_array_equal(
        follow_chain(np.array([2]), chain, np.array([0, 100_000, 2_500_000]), 2.0),
        [[-1, -1, -1, -1]],
    )
    np.testing.assert_array_equal(follow_chain(np.array([0]), prev, times, 2.0), [[-1, -1, -1, -1]])


def test_splits_converted_one_at_a_time_share_a_folder(
    dataroot: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "incremental"
    for split in ("val", "train_val"):
        assert (
            run_cli(
                "convert",
                dataroot,
                "--split",
                split,
                "--out",
                out,
                "--no-progress",
                monkeypatch=monkeypatch,
            )
            == 0
        )
    manifest = json.loads((out / "manifest.json").read_text())
    expected = split_sizes(dataroot, ("val", "train_val"))
    assert {s: v["samples"] for s, v in manifest["splits"].items()} == expected
    assert set(manifest["scenes"]) == {"val", "train_val"}
    locations = {
        row
        for split in expected
        for row in schema.read_split(out, split).column("location").to_pylist()
    }
    assert set(manifest["locations"]) == locations
    assert all((out / "maps" / f"{loc}.drivable.wkb").is_file() for loc in locations)
