"""The typed manifest (trajbench.schema.manifest) and what provenance reads from it.

A manifest read and written again is the same object (the on-disk format is a
contract); a field of the wrong type is an error naming the file and the field; the
data source is told from typed fields only, not from a search of the manifest's text.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from trajbench.core.errors import DataError
from trajbench.core.io import atomic_write_json
from trajbench.eval import provenance
from trajbench.schema import SCHEMA_VERSION
from trajbench.schema.manifest import Manifest, ShardEntry, SplitCount

# the shape the converter core writes (values shortened)
CONVERTED: dict[str, Any] = {
    "schema_version": SCHEMA_VERSION,
    "source": "scenarionet",
    "source_label": "ScenarioNet nuscenes (/data/scenarionet-nuscenes-mini)",
    "data_source": "real nuScenes v1.0-trainval via ScenarioNet",
    "fingerprint": "ab" * 32,
    "config": {"frame": "agent", "lane_segment_points": 10, "neighbor_types": ["vehicle"]},
    "splits": {"train": {"samples": 7, "shards": 2}, "val": {"samples": 3, "shards": 1}},
    "shards": {
        "train": [
            {"file": "shard-00000.parquet", "rows": 4, "bytes": 100, "sha256": "c" * 64},
            {"file": "shard-00001.parquet", "rows": 3, "bytes": 90, "sha256": "d" * 64},
        ],
        "val": [{"file": "shard-00000.parquet", "rows": 3, "bytes": 80, "sha256": "e" * 64}],
    },
    "history_steps": 5,
    "future_steps": 12,
    "sample_rate_hz": 2.0,
    "lane_segment_points": 10,
    "locations": ["boston-seaport", "singapore-onenorth"],
    "scenarionet": {"versions": ["nuscenesv1.0-trainval"], "scenarios": 2},
    "split": {"mode": "seeded scene split", "seed": 0},
}


def _write(root: Path, data: dict[str, Any]) -> Path:
    atomic_write_json(root / "manifest.json", data)
    return root


def test_round_trip_is_exact_and_typed(tmp_path: Path) -> None:
    manifest = Manifest.read(_write(tmp_path, CONVERTED))
    assert manifest.to_json() == CONVERTED
    assert manifest.splits == {"train": SplitCount(7, 2), "val": SplitCount(3, 1)}
    assert manifest.shards is not None and manifest.shards["val"] == (
        ShardEntry("shard-00000.parquet", 3, 80, "e" * 64),
    )
    assert manifest.sample_counts() == {"train": 7, "val": 3}
    assert manifest.locations == ("boston-seaport", "singapore-onenorth")
    assert set(manifest.extra) == {"scenarionet", "split"}
    before = (tmp_path / "manifest.json").read_bytes()
    manifest.write(tmp_path)
    assert (tmp_path / "manifest.json").read_bytes() == before


def test_partial_manifests_keep_what_they_have() -> None:
    manifest = Manifest.from_json({"schema_version": "1.0", "splits": {"mini_train": 5}})
    assert manifest.splits == {"mini_train": SplitCount(5)} and manifest.shards is None
    assert manifest.source is None and manifest.dataset_version is None
    assert Manifest.from_json({"version": "v1.0-mini"}).dataset_version == "v1.0-mini"
    both = Manifest.from_json({"nuscenes_version": "v1.0-trainval", "version": "x"})
    assert both.dataset_version == "v1.0-trainval"
    assert Manifest().with_fields({"data_source": "x", "scenes": {"val": 1}}).to_json() == {
        "data_source": "x",
        "scenes": {"val": 1},
    }


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("source", 3, "'source' must be a string"),
        ("splits", {"train": {"count": 3}}, "'splits.train' must be"),
        ("splits", [1, 2], "'splits' must be an object"),
        ("shards", {"train": [{"rows": 1}]}, "'shards.train' must be"),
        (
            "shards",
            {"train": [{"file": "a", "rows": "4"}]},
            "'shards.train.rows' must be an integer",
        ),
        ("history_steps", True, "'history_steps' must be an integer"),
        ("locations", "boston", "'locations' must be a list of strings"),
        ("config", [], "'config' must be an object"),
    ],
)
def test_a_field_of_the_wrong_type_is_named(
    tmp_path: Path, field: str, value: Any, message: str
) -> None:
    _write(tmp_path, {**CONVERTED, field: value})
    with pytest.raises(DataError, match=message) as caught:
        Manifest.read(tmp_path)
    assert str(tmp_path / "manifest.json") in str(caught.value)


def test_split_names_and_shard_entries_come_from_the_typed_record(tmp_path: Path) -> None:
    import trajbench.schema.manifest
    from trajbench.eval import evaluation
    from trajbench.harness import options as training

    assert trajbench.schema.manifest.Manifest is trajbench.schema.manifest.Manifest  # one class
    manifest = Manifest.read(_write(tmp_path, CONVERTED))
    for folder in ("maps", "zz_extra", "train"):
        (tmp_path / folder).mkdir()
    # listed splits in the manifest's order (not sorted), the folders are not consulted
    listed = {**CONVERTED, "splits": {"val": 3, "train": {"samples": 7}}}
    assert Manifest.from_json(listed).split_names(tmp_path) == ["val", "train"]
    for reader in (evaluation.available_splits, training.manifest_splits):
        assert reader(listed, tmp_path) == ["val", "train"]  # parsed JSON
        assert reader(manifest, tmp_path) == ["train", "val"]  # typed
        # no splits listed: the folders, sorted, without maps/
        assert reader({"schema_version": SCHEMA_VERSION}, tmp_path) == ["train", "zz_extra"]
        with pytest.raises(DataError, match=r"manifest\.json: field 'splits'"):
            reader({"splits": [1]}, tmp_path)
    entries = manifest.shard_entries("train")
    assert entries is not None and list(entries) == ["shard-00000.parquet", "shard-00001.parquet"]
    assert entries["shard-00001.parquet"] == ShardEntry("shard-00001.parquet", 3, 90, "d" * 64)
    assert manifest.shard_entries("test") is None and Manifest().shard_entries("train") is None


def test_read_existing_takes_any_version_and_no_file(tmp_path: Path) -> None:
    assert Manifest.read_existing(tmp_path) is None
    _write(tmp_path, {})
    assert Manifest.read_existing(tmp_path) is None
    _write(tmp_path, {**CONVERTED, "schema_version": "0.9"})
    found = Manifest.read_existing(tmp_path)
    assert found is not None and found.schema_version == "0.9"
    with pytest.raises(DataError, match="schema version"):
        Manifest.read(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps([1]))
    with pytest.raises(DataError, match="expected a JSON object"):
        Manifest.read_existing(tmp_path)


def test_data_source_reads_typed_fields_not_the_text(tmp_path: Path) -> None:
    # a trainval ScenarioNet conversion kept in a folder whose name says "nuscenes-mini":
    # the text search it replaces called this mini
    trainval = provenance.data_source(_write(tmp_path, CONVERTED))
    assert (trainval.kind, trainval.label, trainval.mini) == (
        "scenarionet",
        provenance.DATA_SOURCE_SCENARIONET,
        False,
    )
    assert trainval.splits == {"train": 7, "val": 3}
    mini = provenance.data_source(
        _write(tmp_path, {**CONVERTED, "data_source": "real nuScenes v1.0-mini via ScenarioNet"})
    )
    assert (mini.label, mini.mini) == (provenance.DATA_SOURCE_SCENARIONET_MINI, True)
    nuscenes = {**CONVERTED, "source": "nuscenes", "data_source": "nuScenes v1.0-mini"}
    by_version = provenance.data_source(
        _write(tmp_path, {**nuscenes, "nuscenes_version": "v1.0-trainval"})
    )
    assert by_version.label == provenance.DATA_SOURCE_NUSCENES_FULL


def test_data_fingerprint_names_the_data_not_the_folder(tmp_path: Path) -> None:
    """Tables print `data fingerprint`: the same manifest in two folders gives the same
    text; one shard's sha256 changed gives another shards digest; the source fingerprint
    is its first 16 hex digits; a manifest without shard hashes says so."""
    import hashlib

    from trajbench.harness.sweep.describe import data_fingerprint_text

    def folder(name: str, manifest: dict[str, Any]) -> Path:
        root = tmp_path / name
        root.mkdir()
        atomic_write_json(root / "manifest.json", manifest)
        return root

    text = data_fingerprint_text(folder("a", CONVERTED))
    assert text == data_fingerprint_text(folder("b", CONVERTED))
    lines = "".join(
        f"{split}/{entry['file']}:{entry['sha256']}\n"
        for split in ("train", "val")
        for entry in CONVERTED["shards"][split]
    )
    assert (
        text == f"source files {'ab' * 8}, shards {hashlib.sha256(lines.encode()).hexdigest()[:16]}"
    )
    changed = json.loads(json.dumps(CONVERTED))
    changed["shards"]["val"][0]["sha256"] = "f" * 64
    other = data_fingerprint_text(folder("c", changed))
    assert other.startswith(f"source files {'ab' * 8}, shards ") and other != text
    unhashed = json.loads(json.dumps(CONVERTED))
    del unhashed["shards"]["val"][0]["sha256"]
    del unhashed["fingerprint"]
    assert data_fingerprint_text(folder("d", unhashed)) == (
        "source files not recorded, shards not recorded"
    )


def test_training_software_names_each_distinct_install(tmp_path: Path) -> None:
    """Tables print `training software` from the runs' env.json: distinct version sets
    with their run counts, `?` for a package an older env.json lacks, untrained folders
    skipped."""
    from trajbench.harness.sweep.describe import training_software_text

    def run(name: str, env: dict[str, Any] | None) -> Path:
        folder = tmp_path / name
        folder.mkdir()
        if env is not None:
            atomic_write_json(folder / "env.json", env)
        return folder

    new = {"torch": "2.13.0+cpu", "numpy": "1.26.4", "device": "cpu"}
    packages = {"transformers": "5.27.1", "tokenizers": "0.23.3", "safetensors": "0.8.0",
                "mambapy": "1.2.0", "pandas": "2.3.3"}  # fmt: skip
    runs = [
        run("a", {**new, "packages": packages}),
        run("b", {**new, "packages": packages}),
        run("old", new),  # written before env.json recorded the packages
        run("cv", None),  # a baseline without training
    ]
    assert training_software_text(runs) == (
        "torch 2.13.0+cpu, numpy 1.26.4, transformers 5.27.1, tokenizers 0.23.3, "
        "safetensors 0.8.0, mambapy 1.2.0 (2 runs); "
        "torch 2.13.0+cpu, numpy 1.26.4, transformers ?, tokenizers ?, safetensors ?, "
        "mambapy ? (1 run)"
    )
    assert training_software_text([runs[3]]) == "not recorded (no trained run)"
