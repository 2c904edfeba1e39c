"""trajbench.core.splits (the one parser of nuscenes_scene_splits.json) and trajbench.core.sources
(every data-source label): the facts they hold, and the copies not yet moved agree."""

from __future__ import annotations

import json

from trajbench.converters import nuscenes, synthetic
from trajbench.converters.scenarionet import data_source_label
from trajbench.core import sources, splits
from trajbench.eval import provenance


def test_scene_splits_are_the_devkit_lists_cut_for_prediction() -> None:
    read = splits.read_scene_splits()
    assert read.num_in_train_val == 200
    assert {name: len(s) for name, s in read.official.items()} == {
        "train": 700,
        "val": 150,
        "test": 150,
        "mini_train": 8,
        "mini_val": 2,
    }
    cut = splits.nuscenes_scene_splits()
    assert {name: len(s) for name, s in cut.items()} == {
        "mini_train": 8,
        "mini_val": 2,
        "train_val": 200,
        "train": 500,
        "val": 150,
        "test": 150,
    }
    assert cut["train_val"] + cut["train"] == read.official["train"]
    big = ("train_val", "train", "val", "test")
    assert sum(len(cut[s]) for s in big) == len(set().union(*(cut[s] for s in big))) == 1000
    assert set(cut["mini_train"] + cut["mini_val"]) <= set(
        read.official["train"] + read.official["val"]
    )
    raw = json.loads(splits.SCENE_SPLITS_FILE.read_text())
    assert read.official == raw["scenes"]


def test_copies_not_yet_moved_agree_with_the_loader() -> None:
    # converters/nuscenes.py and converters/synthetic.py still parse the file themselves
    cut = splits.nuscenes_scene_splits()
    for name in ("mini_train", "mini_val", "train_val", "train", "val", "test"):
        assert nuscenes.official_split_scenes(name) == cut[name], name
    assert nuscenes.SCENE_SPLITS_FILE == splits.SCENE_SPLITS_FILE
    assert synthetic.SCENE_SPLITS_FILE.resolve() == splits.SCENE_SPLITS_FILE
    assert synthetic.NUM_IN_TRAIN_VAL == splits.read_scene_splits().num_in_train_val
    assert (
        nuscenes.SYNTHETIC_MARKER
        == synthetic.MARKER_FILE
        == sources.SYNTHETIC_MARKER
        == "SYNTHETIC.json"
    )


def test_data_source_labels_verbatim() -> None:
    label = sources.scenarionet_manifest_label
    assert label(["nuscenes"], ["v1.0-mini"]) == "real nuScenes v1.0-mini via ScenarioNet"
    assert (
        label(["nuscenes"], ["nuscenesv1.0-trainval"])
        == "real nuScenes v1.0-trainval via ScenarioNet"
    )
    assert (
        label(["nuscenes"], ["v1.0-mini"], True)
        == "synthetic nuScenes-format dataroot via ScenarioNet"
    )
    assert label(["waymo", "nuscenes", "waymo"], ["v1"]) == "ScenarioNet nuscenes+waymo"
    assert label(["nuscenes"], []) == "ScenarioNet nuscenes"
    assert data_source_label is label
    assert sources.nuscenes_manifest_label("v1.0-mini", False) == "nuScenes v1.0-mini"
    assert (
        sources.nuscenes_manifest_label("v1.0-mini", True) == "synthetic nuScenes-format dataroot"
    )
    assert (
        provenance.DATA_SOURCE_SYNTHETIC,
        provenance.DATA_SOURCE_SCENARIONET_MINI,
        provenance.DATA_SOURCE_SCENARIONET,
        provenance.DATA_SOURCE_NUSCENES_MINI,
        provenance.DATA_SOURCE_NUSCENES_FULL,
    ) == (
        "synthetic",
        "real nuScenes-mini via ScenarioNet",
        "real nuScenes via ScenarioNet",
        "real nuScenes v1.0-mini",
        "full nuScenes (v1.0-trainval)",
    )
