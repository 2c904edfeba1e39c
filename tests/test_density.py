"""`trajbench synth --density realistic`: real trainval's density, category mix and map
extent on a small dataroot, and the statistics file written beside it."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from trajbench.converters.synthetic import (
    LOCATIONS,
    REAL_TRAINVAL,
    STATS_FILE,
    SynthConfig,
    category_group,
    density_config,
    write_dataroot,
)
from trajbench.core.errors import ConfigError

VERSION = "v1.0-trainval"
SCENES = 12  # scenes differ a lot (as real ones do: 592-4622 annotations in mini)
LOCATION = "singapore-onenorth"  # one map, the smallest canvas: a fast test


@pytest.fixture(scope="module")
def realistic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synthetic-realistic")
    config = density_config("realistic", scenes=SCENES, seed=0, location=LOCATION)
    return write_dataroot(root, config)


def _load(root: Path, name: str) -> list[dict]:
    return json.loads((root / VERSION / f"{name}.json").read_text())


def test_annotations_per_keyframe_within_ten_percent_of_real(realistic: Path) -> None:
    samples, annotations = _load(realistic, "sample"), _load(realistic, "sample_annotation")
    per_keyframe = len(annotations) / len(samples)
    target = REAL_TRAINVAL["annotations_per_keyframe"]
    assert abs(per_keyframe - target) <= 0.1 * target, per_keyframe


def test_prediction_entries_per_keyframe_are_like_real(realistic: Path) -> None:
    stats = json.loads((realistic / STATS_FILE).read_text())["synthetic"]
    entries = json.loads((realistic / "maps" / "prediction" / "prediction_scenes.json").read_text())
    assert stats["prediction_entries"] == sum(len(v) for v in entries.values())
    per_keyframe = stats["prediction_entries"] / len(_load(realistic, "sample"))
    target = REAL_TRAINVAL["prediction_entries_per_keyframe"]  # 1.46
    assert 0.5 * target <= per_keyframe <= 2.0 * target, per_keyframe


def test_category_mix_and_track_lengths_are_like_real(realistic: Path) -> None:
    category = {r["token"]: r["name"] for r in _load(realistic, "category")}
    instances = _load(realistic, "instance")
    counts: Counter[str] = Counter()
    for inst in instances:
        counts[category_group(category[inst["category_token"]])] += inst["nbr_annotations"]
    total = sum(counts.values())
    for group, share in REAL_TRAINVAL["category_group_shares"].items():
        # every group present, each share within 0.6x-1.6x of real (cyclists: 1 % of boxes)
        assert 0.6 * share <= counts[group] / total <= 1.6 * share + 0.01, (group, counts)
    mean_track = total / len(instances)
    assert 0.7 * REAL_TRAINVAL["mean_track_length_keyframes"] <= mean_track <= 1.4 * 18.1


def test_static_objects_carry_no_attribute_and_vehicles_do(realistic: Path) -> None:
    category = {r["token"]: r["name"] for r in _load(realistic, "category")}
    kind = {r["token"]: category[r["category_token"]] for r in _load(realistic, "instance")}
    for ann in _load(realistic, "sample_annotation"):
        name = kind[ann["instance_token"]]
        assert (ann["attribute_tokens"] == []) == name.startswith(
            ("movable_object", "static_object")
        )


def test_city_maps_cover_the_canvas_and_stats_match_the_files(realistic: Path) -> None:
    stats = json.loads((realistic / STATS_FILE).read_text())
    assert stats["density"] == "realistic"
    synth = stats["synthetic"]
    assert synth["annotations"] == len(_load(realistic, "sample_annotation"))
    assert set(synth["maps"]) == {LOCATION}
    for location, record in synth["maps"].items():
        data = json.loads((realistic / "maps" / "expansion" / f"{location}.json").read_text())
        width, height, _ = LOCATIONS[location]
        xs = np.array([n["x"] for n in data["node"]])
        ys = np.array([n["y"] for n in data["node"]])
        assert xs.min() >= 0 and ys.min() >= 0 and xs.max() <= width and ys.max() <= height
        assert xs.max() - xs.min() > 0.75 * width and ys.max() - ys.min() > 0.75 * height
        assert record["lanes"] == len(data["lane"]) > 800  # ~340 per km2 over 3.2 km2
        assert record["lane_connectors"] == len(data["lane_connector"]) > 1200
        area = width * height / 1e6
        assert record["lanes_per_km2"] == pytest.approx(len(data["lane"]) / area)
        assert (
            record["json_bytes"]
            == (realistic / "maps" / "expansion" / f"{location}.json").stat().st_size
        )
    assert (
        synth["json_bytes"]["sample_annotation.json"]
        == (realistic / VERSION / "sample_annotation.json").stat().st_size
    )


def test_light_stays_the_default_and_unknown_densities_are_refused(tmp_path: Path) -> None:
    assert SynthConfig().density == "light" and not SynthConfig().city_map
    assert density_config("light") == SynthConfig()
    with pytest.raises(ConfigError, match="unknown density"):
        density_config("dense")
    with pytest.raises(ConfigError, match="unknown density"):
        SynthConfig(density="dense").validate()
    with pytest.raises(ConfigError, match="unknown location"):
        SynthConfig(location="paris").validate()
