"""ScenarioNet ``--time-grid nuscenes|native``: the grid each writes, and that native
keeps the scenarios' 10 Hz points with the source benchmark's lengths."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from scenarionet_fixtures import (
    nuscenes_like,
    waymo_scenario,
    write_scenarios,
    write_waymo_scenarios,
)

from trajbench import schema
from trajbench.cli import app
from trajbench.converters.common import ConvertConfig
from trajbench.converters.scenarionet import convert_scenarionet
from trajbench.core.errors import ConfigError

REPO = Path(__file__).resolve().parent.parent
REAL_SCENE = "sd_nuscenes_v1.0-mini_scene-0061.pkl"


def samples_by_id(out: Path) -> dict[str, dict[str, Any]]:
    manifest = json.loads((out / "manifest.json").read_text())
    found = {}
    for split in manifest["splits"]:
        for sample in schema.iter_samples(schema.read_split(out, split)):
            found[sample["sample_id"]] = sample
    return found


def grid_of(out: Path) -> dict[str, Any]:
    """The manifest's grid, checked against every shard's file metadata."""
    grid = json.loads((out / "manifest.json").read_text())["time_grid"]
    for path in out.glob("*/shard-*.parquet"):
        meta = pq.ParquetFile(path).schema_arrow.metadata
        assert int(meta[b"trajbench.history_steps"]) == grid["history_steps"]
        assert int(meta[b"trajbench.future_steps"]) == grid["future_steps"]
        assert float(meta[b"trajbench.time_step_s"]) == grid["step_s"]
    return grid


@pytest.fixture(scope="module")
def real_scene(
    shared_data: Callable[[str], Path], tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, Path]:
    """One real nuScenes-mini scene converted on the nuScenes grid and on its native one."""
    source = tmp_path_factory.mktemp("real-src")
    shutil.copy(shared_data("scenarionet-nuscenes-mini") / REAL_SCENE, source / REAL_SCENE)
    keyframes, native = (tmp_path_factory.mktemp(name) for name in ("keyframes", "native"))
    convert_scenarionet(source, keyframes, ConvertConfig(), progress=False)
    convert_scenarionet(source, native, ConvertConfig(), progress=False, time_grid="native")
    return keyframes, native


def test_real_nuscenes_native_grid_is_the_10hz_points_of_the_keyframe_samples(
    real_scene: tuple[Path, Path],
) -> None:
    keyframes, native = real_scene
    assert grid_of(keyframes) == {"step_s": 0.5, "history_steps": 5, "future_steps": 12}
    assert grid_of(native) == {"step_s": 0.1, "history_steps": 21, "future_steps": 60}
    coarse, fine = samples_by_id(keyframes), samples_by_id(native)
    # the same targets at the same keyframes (every real track is valid between keyframes)
    assert len(coarse) > 50 and set(fine) == set(coarse)
    for sample_id, a in coarse.items():
        b = fine[sample_id]
        assert b["target_history"].shape == (21, 2) and b["target_future"].shape == (60, 2)
        assert b["neighbor_history"].shape[1:] == (21, 2)
        # every 5th native point is a keyframe point, in the same agent frame
        np.testing.assert_array_equal(b["target_history"][::5], a["target_history"])
        np.testing.assert_array_equal(b["target_history_mask"][::5], a["target_history_mask"])
        np.testing.assert_array_equal(b["target_future"][4::5], a["target_future"])
        assert b["origin_x"] == a["origin_x"] and b["origin_yaw"] == a["origin_yaw"]
        # ScenarioNet interpolated linearly between keyframes: 0.1 s is 1/5 of the way
        # from the current position (the origin) to the 0.5 s keyframe
        np.testing.assert_allclose(b["target_future"][0], a["target_future"][0] / 5, atol=1e-3)
    manifest = json.loads((native / "manifest.json").read_text())
    assert manifest["selection"]["time_grid"] == "native"
    assert manifest["selection"]["dataset_rule"] == "nuscenes"


def test_waymo_native_grid_samples_the_current_time_only(tmp_path: Path) -> None:
    folder = write_waymo_scenarios(tmp_path / "src", [waymo_scenario()])
    keyframes, native = tmp_path / "keyframes", tmp_path / "native"
    convert_scenarionet(
        folder, keyframes, ConvertConfig(), progress=False, split_mode="single", splits=("test",)
    )
    convert_scenarionet(
        folder,
        native,
        ConvertConfig(),
        progress=False,
        split_mode="single",
        splits=("test",),
        time_grid="native",
    )
    assert grid_of(native) == {"step_s": 0.1, "history_steps": 11, "future_steps": 80}
    # on the keyframe grid, car "8" (valid from step 10; the sdc "7" is left out) is a
    # target at keyframes 10..30; natively only at current_time_index 10
    assert len(samples_by_id(keyframes)) == len(range(10, 31, 5))
    (sample,) = samples_by_id(native).values()
    assert sample["instance_token"] == "8" and sample["sample_token"].endswith("step010")
    assert sample["target_history_mask"].tolist() == [False] * 10 + [True]
    # heading north at 12 m/s: the agent frame is the global one shifted to the car
    np.testing.assert_allclose(sample["target_future"][:, 0], 0.0, atol=1e-4)
    np.testing.assert_allclose(sample["target_future"][:, 1], 1.2 * np.arange(1, 81), atol=1e-3)
    assert sample["neighbor_id"] == ["9"] and sample["neighbor_history_mask"].all()


def test_waymo_without_current_time_index_uses_step_10(tmp_path: Path) -> None:
    scenario = waymo_scenario()
    del scenario["metadata"]["current_time_index"]
    folder = write_waymo_scenarios(tmp_path / "src", [scenario])
    convert_scenarionet(
        folder, tmp_path / "out", ConvertConfig(), progress=False, split_mode="single", splits=("test",),
        time_grid="native",
    )  # fmt: skip
    (sample,) = samples_by_id(tmp_path / "out").values()
    assert sample["sample_token"].endswith("step010")


def test_native_refuses_unknown_datasets_and_mixed_grids(tmp_path: Path) -> None:
    other = waymo_scenario("0123456789abcdef")
    other["metadata"]["dataset"] = "nuplan"
    folder = write_waymo_scenarios(tmp_path / "unknown", [other])
    with pytest.raises(
        ConfigError, match=r"sd_waymo_v1\.2_0123456789abcdef\.pkl: dataset 'nuplan'"
    ):
        convert_scenarionet(
            folder, tmp_path / "a", ConvertConfig(), progress=False, time_grid="native"
        )
    mixed = write_scenarios(tmp_path / "mixed", [nuscenes_like("scene-a")])
    write_waymo_scenarios(mixed, [waymo_scenario()])
    with pytest.raises(ConfigError, match="a shard folder has one grid"):
        convert_scenarionet(
            mixed, tmp_path / "b", ConvertConfig(), progress=False, time_grid="native"
        )
    with pytest.raises(ConfigError, match="--time-grid must be one of"):
        convert_scenarionet(mixed, tmp_path / "c", ConvertConfig(), progress=False, time_grid="5hz")
    for name in "abc":
        assert not (tmp_path / name).exists()


def run_cli(args: list[str], monkeypatch: pytest.MonkeyPatch) -> int:
    monkeypatch.setattr(sys, "argv", ["trajbench", *args])
    try:
        app()
    except SystemExit as done:
        return int(done.code or 0)
    return 0


def test_cli_default_is_the_explicit_nuscenes_grid(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = write_scenarios(tmp_path / "src", [nuscenes_like("scene-a"), nuscenes_like("scene-b")])
    base = ["convert", "--source", "scenarionet", str(folder), "--no-progress"]
    for name, extra in (("default", []), ("explicit", ["--time-grid", "nuscenes"])):
        assert run_cli([*base, "--out", str(tmp_path / name), *extra], monkeypatch) == 0
    spec = importlib.util.spec_from_file_location(
        "compare_shards", REPO / "scripts" / "compare_shards.py"
    )
    assert spec is not None and spec.loader is not None
    compare_shards = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(compare_shards)
    result = compare_shards.compare(tmp_path / "default", tmp_path / "explicit", set())
    assert compare_shards.identical(result) and result["rows"] > 0
    assert grid_of(tmp_path / "default") == {"step_s": 0.5, "history_steps": 5, "future_steps": 12}
    capsys.readouterr()
    bad = [*base, "--out", str(tmp_path / "bad"), "--time-grid", "hourly"]
    assert run_cli(bad, monkeypatch) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--time-grid must be one of" in err, err
    assert not (tmp_path / "bad").exists()
