"""The agents' sizes: ``target_size`` [2] and ``neighbor_size`` [N, 2] (length, width in m
at the sample's current step), written where the source has them.

Checked against the sources themselves: the real ScenarioNet scenes' ``length`` /
``width`` state arrays (../shared/data), a synthetic nuScenes dataroot's
``sample_annotation.size`` ([width, length, height]), a hand-made scenario whose size
changes with time (the current step's value is the one kept), and refusals of sizes
that are not finite and >= 0.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scenarionet_fixtures import nuscenes_like, write_scenarios

from trajbench import schema
from trajbench.converters.common import ConvertConfig
from trajbench.converters.nuscenes import convert_nuscenes
from trajbench.converters.scenarionet import convert_scenarionet, load_pickle
from trajbench.core.errors import DataError

REAL_SCENES = ("scene-0061", "scene-0655")  # the two smallest of the eight
# one hand-made scene, all in one split
SINGLE = {"split_mode": "single", "splits": ["train"], "progress": False}


def _step(sample: dict) -> int:
    """The 10 Hz step of a ScenarioNet sample (its token ends in ``step<s>``)."""
    return int(sample["sample_token"].rsplit("step", 1)[1])


def _box(tracks: dict, object_id: str, step: int) -> np.ndarray:
    """A pickle track's length and width at ``step``, as float32 (the column's type)."""
    state = tracks[object_id]["state"]
    return np.array([state["length"][step][0], state["width"][step][0]], np.float32)


@pytest.fixture(scope="module")
def real_pair(
    shared_data: Callable[[str], Path], tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, Path]:
    source = shared_data("scenarionet-nuscenes-mini")
    folder = tmp_path_factory.mktemp("real-sizes") / "in"
    folder.mkdir()
    for scene in REAL_SCENES:
        name = f"sd_nuscenes_v1.0-mini_{scene}.pkl"
        shutil.copy(source / name, folder / name)
    out = folder.parent / "out"
    convert_scenarionet(folder, out, ConvertConfig(), progress=False)
    return folder, out


def test_real_scenarionet_sizes_equal_the_pickles(real_pair: tuple[Path, Path]) -> None:
    folder, out = real_pair
    raw = {
        p.name.split("_")[-1][: -len(".pkl")]: load_pickle(p) for p in sorted(folder.glob("*.pkl"))
    }
    rows = list(schema.iter_samples(schema.read_split(out, "mini_train")))
    assert len(rows) == 52 + 36
    neighbours = 0
    sizes: set[tuple[float, ...]] = set()
    for row in rows:
        tracks, step = raw[row["scene_name"]]["tracks"], _step(row)
        np.testing.assert_array_equal(row["target_size"], _box(tracks, row["instance_token"], step))
        assert row["neighbor_size"].shape == (row["neighbor_count"], 2)
        for j, object_id in enumerate(row["neighbor_id"]):
            np.testing.assert_array_equal(row["neighbor_size"][j], _box(tracks, object_id, step))
            neighbours += 1
        # the equality above compares recorded sizes, never the (0, 0) of "unknown"
        assert np.all(row["target_size"] > 0.0), row["sample_id"]
        sizes.add(tuple(row["target_size"].tolist()))
    assert neighbours > 500
    # per-track values, not one default written for every target: one size per target car
    assert len(sizes) == len({row["instance_token"] for row in rows}) > 1


def test_size_is_the_current_steps_and_unknown_is_zero(tmp_path: Path) -> None:
    scenario = nuscenes_like("scene-size")
    car = scenario["tracks"]["car"]["state"]
    steps = len(car["valid"])
    car["length"] = (4.0 + 0.01 * np.arange(steps))[:, None]  # grows 0.1 m a second
    car["width"] = np.full((steps, 1), 1.9)
    walker = scenario["tracks"]["walker"]["state"]
    del walker["length"], walker["width"]  # no size recorded: 0, 0 (unknown)
    out = tmp_path / "out"
    convert_scenarionet(
        write_scenarios(tmp_path / "in", [scenario]), out, ConvertConfig(), **SINGLE
    )
    rows = list(schema.iter_samples(schema.read_split(out, "train")))
    cars = [r for r in rows if r["instance_token"] == "car"]
    assert len(cars) >= 2
    for row in cars:
        step = _step(row)
        np.testing.assert_allclose(row["target_size"], [4.0 + 0.01 * step, 1.9], atol=1e-6)
        if "walker" in row["neighbor_id"]:
            assert not row["neighbor_size"][row["neighbor_id"].index("walker")].any()
    assert len({float(r["target_size"][0]) for r in cars}) == len(cars)


@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf")])
def test_bad_scenarionet_size_is_refused(tmp_path: Path, value: float) -> None:
    scenario = nuscenes_like("scene-bad-size")
    scenario["tracks"]["car"]["state"]["width"][30, 0] = value
    folder = write_scenarios(tmp_path / "in", [scenario])
    with pytest.raises(DataError, match=r"car.*valid step 30: expected finite sizes >= 0 m"):
        convert_scenarionet(folder, tmp_path / "out", ConvertConfig(), **SINGLE)
    assert not (tmp_path / "out").exists()


def test_nuscenes_sizes_equal_sample_annotation(synthetic_dataroot: Path, tmp_path: Path) -> None:
    out = tmp_path / "nus"
    convert_nuscenes(
        synthetic_dataroot, out, version="v1.0-trainval", splits=["val"], progress=False
    )
    annotations = json.loads(
        (synthetic_dataroot / "v1.0-trainval" / "sample_annotation.json").read_text()
    )
    size = {(a["instance_token"], a["sample_token"]): a["size"] for a in annotations}
    rows = list(schema.iter_samples(schema.read_split(out, "val")))
    assert rows
    neighbours = 0
    for row in rows:
        width, length, _ = size[(row["instance_token"], row["sample_token"])]
        np.testing.assert_array_equal(row["target_size"], np.float32([length, width]))
        for j, instance in enumerate(row["neighbor_id"]):
            width, length, _ = size[(instance, row["sample_token"])]
            np.testing.assert_array_equal(row["neighbor_size"][j], np.float32([length, width]))
            neighbours += 1
    assert neighbours > 0
