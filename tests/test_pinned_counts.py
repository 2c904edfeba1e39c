"""Synthetic sample counts pinned to literal numbers.

Other tests check counts against each other (the converted samples equal the prediction
split's entries, the marker agrees with the tables); a change that moves both sides at
once passes those. These pins catch it: the same generator settings must give the same
scenes, table sizes, prediction entries and converted samples, exactly. The numbers were
read off `trajbench synth` + `trajbench convert` (trajbench.converters.synthetic / trajbench.converters.nuscenes).
A deliberate change to the generator or the selection rules updates
them in the same commit, saying why.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from trajbench.converters.nuscenes import convert_nuscenes
from trajbench.converters.synthetic import MARKER_FILE, SynthConfig, write_dataroot

SPLITS = ("mini_train", "mini_val", "train", "train_val", "val")
TABLES = ("scene", "sample", "instance", "sample_annotation")


def _tables(root: Path, version: str) -> dict[str, int]:
    return {name: len(json.loads((root / version / f"{name}.json").read_text())) for name in TABLES}


def _scenes(root: Path, version: str) -> list[str]:
    return [s["name"] for s in json.loads((root / version / "scene.json").read_text())]


def _entries(root: Path) -> dict[str, int]:
    marker: dict[str, Any] = json.loads((root / MARKER_FILE).read_text())
    return {split: int(marker["prediction_entries"][split]) for split in SPLITS}


def _converted(root: Path, out: Path, version: str, splits: tuple[str, ...]) -> dict[str, int]:
    manifest = convert_nuscenes(root, out, version=version, splits=splits, progress=False)
    return {split: int(v["samples"]) for split, v in manifest["splits"].items()}


def test_session_dataroot(synthetic_dataroot: Path, tmp_path: Path) -> None:
    """tests/conftest.py's dataroot (6 scenes, seed 0): also the data of the committed
    regression baseline (leaderboards/regression.json trains on train, reports val)."""
    version = "v1.0-trainval"
    assert _scenes(synthetic_dataroot, version) == [
        "scene-0061", "scene-0103", "scene-0301", "scene-0302", "scene-0303", "scene-0655",
    ]  # fmt: skip
    assert _tables(synthetic_dataroot, version) == {
        "scene": 6, "sample": 240, "instance": 112, "sample_annotation": 2325,
    }  # fmt: skip
    assert _entries(synthetic_dataroot) == {
        "mini_train": 152, "mini_val": 22, "train": 195, "train_val": 140, "val": 22,
    }  # fmt: skip
    assert _converted(synthetic_dataroot, tmp_path / "out", version, ("train", "val")) == {
        "train": 195, "val": 22,
    }  # fmt: skip


def test_one_scene_dataroot(tmp_path: Path) -> None:
    """tests/test_convert_errors.py's base (1 scene, seed 11): scene-0061 is in mini_train
    and train_val."""
    version = "v1.0-trainval"
    root = write_dataroot(tmp_path / "root", SynthConfig(scenes=1, seed=11))
    assert _scenes(root, version) == ["scene-0061"]
    assert _tables(root, version) == {
        "scene": 1, "sample": 39, "instance": 21, "sample_annotation": 517,
    }  # fmt: skip
    assert _entries(root) == {
        "mini_train": 151, "mini_val": 0, "train": 0, "train_val": 151, "val": 0,
    }  # fmt: skip
    assert _converted(root, tmp_path / "out", version, ("train_val",)) == {"train_val": 151}


@pytest.mark.parametrize(
    ("config", "scenes", "tables", "entries"),
    [
        pytest.param(
            SynthConfig(scenes=4, seed=1),
            ["scene-0061", "scene-0103", "scene-0301", "scene-0655"],
            {"scene": 4, "sample": 162, "instance": 74, "sample_annotation": 1451},
            {"mini_train": 95, "mini_val": 82, "train": 94, "train_val": 28, "val": 82},
            id="trainval-4-scenes-seed-1",  # tests/test_nuscenes_convert.py's dataroot
        ),
        pytest.param(
            SynthConfig(scenes=3, seed=5, version="v1.0-mini"),
            ["scene-0061", "scene-0103", "scene-0655"],
            {"scene": 3, "sample": 120, "instance": 70, "sample_annotation": 1293},
            {"mini_train": 70, "mini_val": 13, "train": 10, "train_val": 60, "val": 13},
            id="mini-3-scenes-seed-5",  # tests/test_nuscenes_convert.py's mini dataroot
        ),
    ],
)
def test_generator_counts(
    tmp_path: Path,
    config: SynthConfig,
    scenes: list[str],
    tables: dict[str, int],
    entries: dict[str, int],
) -> None:
    """The generator alone: the conversion of these entries is checked (relatively) in
    tests/test_nuscenes_convert.py and pinned above for two dataroots."""
    root = write_dataroot(tmp_path / "root", config)
    assert _scenes(root, config.version) == scenes
    assert _tables(root, config.version) == tables
    assert _entries(root) == entries
