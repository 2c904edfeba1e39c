"""Bad nuScenes input fails with a clear DataError / ConfigError and leaves no shard behind.

Each test breaks one thing in a copy of a one-scene synthetic dataroot, converts it, and
checks the message (file and record named) and that the output folder holds no
``.parquet`` file.
"""

from __future__ import annotations

import json
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from trajbench.cli import app
from trajbench.converters.common import ConvertConfig
from trajbench.converters.nuscenes import convert_nuscenes
from trajbench.converters.synthetic import SynthConfig, write_dataroot
from trajbench.core.errors import ConfigError, DataError

VERSION = "v1.0-trainval"
SPLIT = "train_val"  # the one scene (scene-0061) is in train_val
LOCATION = "boston-seaport"


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataroot(tmp_path_factory.mktemp("base"), SynthConfig(scenes=1, seed=11))


@pytest.fixture
def root(base: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "dataroot"
    shutil.copytree(base, copy)
    return copy


def table(root: Path, name: str) -> list[dict[str, Any]]:
    return json.loads((root / VERSION / f"{name}.json").read_text())


def save(root: Path, name: str, records: Any) -> None:
    (root / VERSION / f"{name}.json").write_text(json.dumps(records))


def prediction_path(root: Path) -> Path:
    return root / "maps" / "prediction" / "prediction_scenes.json"


def first_entry(root: Path) -> tuple[str, str]:
    entries = json.loads(prediction_path(root).read_text())["scene-0061"]
    instance, sample = entries[0].split("_")
    return instance, sample


def target_annotation(root: Path) -> int:
    instance, sample = first_entry(root)
    anns = table(root, "sample_annotation")
    return next(
        i
        for i, a in enumerate(anns)
        if a["instance_token"] == instance and a["sample_token"] == sample
    )


def edit(
    root: Path, name: str, change: Callable[[list[dict[str, Any]]], None]
) -> list[dict[str, Any]]:
    records = table(root, name)
    change(records)
    save(root, name, records)
    return records


def assert_fails(
    root: Path,
    tmp_path: Path,
    error: type[Exception],
    pattern: str,
    split: str = SPLIT,
    workers: int = 1,
) -> None:
    out = tmp_path / "out"
    with pytest.raises(error, match=pattern):
        convert_nuscenes(
            root,
            out,
            version=VERSION,
            splits=[split],
            progress=False,
            config=ConvertConfig(workers=workers),
        )
    left = list(out.rglob("*")) if out.exists() else []
    assert [p for p in left if p.suffix == ".parquet"] == []
    assert left == [], "nothing may be written on bad input"


def test_the_unbroken_copy_converts(root: Path, tmp_path: Path) -> None:
    manifest = convert_nuscenes(
        root, tmp_path / "out", version=VERSION, splits=[SPLIT], progress=False
    )
    assert manifest["splits"][SPLIT]["samples"] > 0


# ----------------------------------------------------------------------------- tables


def test_missing_table(root: Path, tmp_path: Path) -> None:
    (root / VERSION / "sample.json").unlink()
    assert_fails(root, tmp_path, DataError, r"sample\.json: table not found")


def test_missing_version_folder(root: Path, tmp_path: Path) -> None:
    shutil.rmtree(root / VERSION)
    assert_fails(root, tmp_path, DataError, r"v1\.0-trainval: no such folder")


def test_invalid_json(root: Path, tmp_path: Path) -> None:
    path = root / VERSION / "sample_annotation.json"
    path.write_text(path.read_text()[:-200])
    assert_fails(root, tmp_path, DataError, r"sample_annotation\.json: invalid JSON")


def test_table_that_is_not_a_list(root: Path, tmp_path: Path) -> None:
    save(root, "instance", {"token": "x"})
    assert_fails(root, tmp_path, DataError, r"instance\.json: malformed table")


def test_record_missing_a_field(root: Path, tmp_path: Path) -> None:
    records = edit(root, "sample_annotation", lambda r: r[5].pop("translation"))
    token = records[5]["token"]
    assert_fails(
        root,
        tmp_path,
        DataError,
        rf"sample_annotation\.json: record 5 \(token '{token}'\) lacks the field 'translation'",
    )


def test_record_with_a_malformed_field(root: Path, tmp_path: Path) -> None:
    edit(root, "sample_annotation", lambda r: r[3].update(translation=[1.0, 2.0]))
    assert_fails(root, tmp_path, DataError, r"record 3 .*'translation' must be a list of 3 numbers")


def test_timestamp_that_is_not_an_integer(root: Path, tmp_path: Path) -> None:
    edit(root, "sample", lambda r: r[2].update(timestamp="soon"))
    assert_fails(
        root, tmp_path, DataError, r"sample\.json: record 2 .*'timestamp' must be an integer"
    )


def test_duplicate_token(root: Path, tmp_path: Path) -> None:
    records = edit(root, "sample", lambda r: r.append(dict(r[0])))
    assert_fails(
        root, tmp_path, DataError, rf"sample\.json: record {len(records) - 1}: duplicate token"
    )


@pytest.mark.parametrize(
    ("name", "field", "target"),
    [
        ("sample_annotation", "sample_token", "sample.json"),
        ("sample_annotation", "instance_token", "instance.json"),
        ("sample", "scene_token", "scene.json"),
        ("instance", "category_token", "category.json"),
        ("scene", "log_token", "log.json"),
    ],
)
def test_dangling_reference(root: Path, tmp_path: Path, name: str, field: str, target: str) -> None:
    records = edit(root, name, lambda r: r[0].update({field: "nowhere"}))
    token = records[0]["token"]
    assert_fails(
        root,
        tmp_path,
        DataError,
        rf"{name}\.json: record 0 \(token '{token}'\): {field} names no record of {target}",
    )


@pytest.mark.parametrize("pointer", ["prev", "next"])
def test_dangling_prev_or_next(root: Path, tmp_path: Path, pointer: str) -> None:
    records = edit(root, "sample_annotation", lambda r: r[7].update({pointer: "f" * 32}))
    token = records[7]["token"]
    assert_fails(
        root,
        tmp_path,
        DataError,
        rf"record 7 \(token '{token}'\): {pointer} '{'f' * 32}' names no record of sample_annotation\.json",
    )


def test_instance_annotated_twice_in_a_sample(root: Path, tmp_path: Path) -> None:
    def duplicate(records: list[dict[str, Any]]) -> None:
        twin = dict(records[0], token="a" * 32, prev="", next="")
        records.append(twin)

    edit(root, "sample_annotation", duplicate)
    assert_fails(root, tmp_path, DataError, r"is annotated twice in sample")


# ----------------------------------------------------------------------------- split


def test_missing_split_file(root: Path, tmp_path: Path) -> None:
    prediction_path(root).unlink()
    assert_fails(
        root, tmp_path, DataError, r"prediction_scenes\.json: prediction split file not found"
    )


def test_malformed_split_file(root: Path, tmp_path: Path) -> None:
    prediction_path(root).write_text('{"scene-0061": "not a list"}')
    assert_fails(
        root, tmp_path, DataError, r"prediction_scenes\.json: scene 'scene-0061': expected a list"
    )


@pytest.mark.parametrize("part", ["instance", "sample"])
def test_split_entry_naming_an_unknown_token(root: Path, tmp_path: Path, part: str) -> None:
    instance, sample = first_entry(root)
    entry = f"{'0' * 32}_{sample}" if part == "instance" else f"{instance}_{'0' * 32}"
    prediction_path(root).write_text(json.dumps({"scene-0061": [entry]}))
    assert_fails(
        root,
        tmp_path,
        DataError,
        rf"entry '{entry}' names {part} '{'0' * 32}', which is not in .*{part}\.json",
    )


def test_split_entry_without_an_annotation(root: Path, tmp_path: Path) -> None:
    anns = table(root, "sample_annotation")
    samples = [s["token"] for s in table(root, "sample")]
    annotated: dict[str, set[str]] = {}
    for a in anns:
        annotated.setdefault(a["instance_token"], set()).add(a["sample_token"])
    instance = next(i for i, seen in annotated.items() if len(seen) < len(samples))
    other = next(s for s in samples if s not in annotated[instance])
    prediction_path(root).write_text(json.dumps({"scene-0061": [f"{instance}_{other}"]}))
    assert_fails(
        root, tmp_path, DataError, rf"entry '{instance}_{other}': the instance has no annotation"
    )


def test_malformed_split_entry(root: Path, tmp_path: Path) -> None:
    prediction_path(root).write_text(json.dumps({"scene-0061": ["no-underscore-here"]}))
    assert_fails(
        root, tmp_path, DataError, r"entry 'no-underscore-here' is not '<instance>_<sample>'"
    )


def test_split_scene_missing_from_the_version(root: Path, tmp_path: Path) -> None:
    prediction = json.loads(prediction_path(root).read_text())
    prediction["scene-0001"] = prediction["scene-0061"][
        :1
    ]  # scene-0001 is in train_val, not in this dataroot
    prediction_path(root).write_text(json.dumps(prediction))
    assert_fails(
        root,
        tmp_path,
        DataError,
        r"scene 'scene-0001' of split 'train_val' is not in .*scene\.json",
    )


def test_unknown_split_name(root: Path, tmp_path: Path) -> None:
    assert_fails(root, tmp_path, ConfigError, r"unknown split 'test'", split="test")


def test_empty_result(root: Path, tmp_path: Path) -> None:
    prediction_path(root).write_text(json.dumps({"scene-0061": []}))
    assert_fails(root, tmp_path, DataError, r"split 'train_val' has no entries")


# ----------------------------------------------------------------------------- coordinates


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("translation", [float("nan"), 1.0, 0.0]),
        ("translation", [1.0, float("inf"), 0.0]),
        ("rotation", [float("nan"), 0.0, 0.0, 1.0]),
    ],
)
def test_non_finite_target(root: Path, tmp_path: Path, field: str, value: list[float]) -> None:
    index = target_annotation(root)
    records = edit(root, "sample_annotation", lambda r: r[index].update({field: value}))
    token = records[index]["token"]
    assert_fails(
        root,
        tmp_path,
        DataError,
        rf"sample_annotation\.json: record {index} \(token '{token}'\): non-finite translation or rotation",
    )


def test_non_finite_neighbour(root: Path, tmp_path: Path) -> None:
    instance, sample = first_entry(root)
    agents = {
        c["token"]
        for c in table(root, "category")
        if c["name"].split(".")[0] in ("vehicle", "human")
    }
    agent_instances = {i["token"] for i in table(root, "instance") if i["category_token"] in agents}
    anns = table(root, "sample_annotation")
    index = next(
        i
        for i, a in enumerate(anns)
        if a["sample_token"] == sample
        and a["instance_token"] != instance
        and a["instance_token"] in agent_instances
    )
    anns[index]["translation"] = [float("nan")] * 3
    save(root, "sample_annotation", anns)
    assert_fails(
        root, tmp_path, DataError, rf"record {index} \(token '{anns[index]['token']}'\): non-finite"
    )


def _category_token(root: Path, name: str) -> str:
    return next(c["token"] for c in table(root, "category") if c["name"] == name)


def test_split_entry_naming_a_non_agent(root: Path, tmp_path: Path) -> None:
    instance, _ = first_entry(root)
    barrier = _category_token(root, "movable_object.barrier")
    edit(
        root,
        "instance",
        lambda r: next(i for i in r if i["token"] == instance).update(category_token=barrier),
    )
    assert_fails(
        root,
        tmp_path,
        DataError,
        rf"instance '{instance}' is a 'movable_object.barrier', not an agent",
    )


def test_non_finite_non_agent_is_not_used_and_not_an_error(root: Path, tmp_path: Path) -> None:
    # a barrier is neither target nor neighbour: its coordinates are never read
    targets = {e.split("_")[0] for e in json.loads(prediction_path(root).read_text())["scene-0061"]}
    other = next(
        a["instance_token"]
        for a in table(root, "sample_annotation")
        if a["instance_token"] not in targets
    )
    barrier = _category_token(root, "movable_object.barrier")
    edit(
        root,
        "instance",
        lambda r: next(i for i in r if i["token"] == other).update(category_token=barrier),
    )

    def poison(records: list[dict[str, Any]]) -> None:
        for a in records:
            if a["instance_token"] == other:
                a["translation"] = [float("nan")] * 3

    edit(root, "sample_annotation", poison)
    manifest = convert_nuscenes(
        root, tmp_path / "out", version=VERSION, splits=[SPLIT], progress=False
    )
    assert manifest["splits"][SPLIT]["samples"] > 0


# ----------------------------------------------------------------------------- maps


def map_file(root: Path) -> Path:
    return root / "maps" / "expansion" / f"{LOCATION}.json"


@pytest.mark.parametrize("workers", [1, 2])
def test_missing_map_location(root: Path, tmp_path: Path, workers: int) -> None:
    map_file(root).unlink()
    assert_fails(
        root,
        tmp_path,
        DataError,
        rf"{LOCATION}\.json: map expansion file of location '{LOCATION}' not found .*log\.json",
        workers=workers,
    )


@pytest.mark.parametrize("workers", [1, 2])
def test_invalid_map_json(root: Path, tmp_path: Path, workers: int) -> None:
    map_file(root).write_text("{")
    assert_fails(root, tmp_path, DataError, rf"{LOCATION}\.json: invalid JSON", workers=workers)


@pytest.mark.parametrize("workers", [1, 2])
def test_map_without_a_layer(root: Path, tmp_path: Path, workers: int) -> None:
    data = json.loads(map_file(root).read_text())
    del data["arcline_path_3"]
    map_file(root).write_text(json.dumps(data))
    assert_fails(
        root, tmp_path, DataError, r"lacks the layers \['arcline_path_3'\]", workers=workers
    )


@pytest.mark.parametrize("workers", [1, 2])
def test_non_finite_map_node(root: Path, tmp_path: Path, workers: int) -> None:
    data = json.loads(map_file(root).read_text())
    data["node"][4]["x"] = float("nan")
    map_file(root).write_text(json.dumps(data))
    token = data["node"][4]["token"]
    assert_fails(
        root,
        tmp_path,
        DataError,
        rf"{LOCATION}\.json: node\[4\] \(token '{token}'\) has a non-finite coordinate",
        workers=workers,
    )


@pytest.mark.parametrize("workers", [1, 2])
def test_non_finite_arcline(root: Path, tmp_path: Path, workers: int) -> None:
    data = json.loads(map_file(root).read_text())
    lane = data["lane"][2]["token"]
    data["arcline_path_3"][lane][0]["start_pose"][1] = float("inf")
    map_file(root).write_text(json.dumps(data))
    assert_fails(
        root,
        tmp_path,
        DataError,
        rf"arcline_path_3\['{lane}'\]\[0\]: start_pose must be 3 finite numbers",
        workers=workers,
    )


@pytest.mark.parametrize("workers", [1, 2])
def test_unknown_arcline_shape(root: Path, tmp_path: Path, workers: int) -> None:
    data = json.loads(map_file(root).read_text())
    lane = data["lane_connector"][0]["token"]
    data["arcline_path_3"][lane][0]["shape"] = "SSS"
    map_file(root).write_text(json.dumps(data))
    assert_fails(
        root,
        tmp_path,
        DataError,
        rf"arcline_path_3\['{lane}'\]\[0\]: unknown shape 'SSS'",
        workers=workers,
    )


def test_broken_map_of_an_unused_location_is_not_read(root: Path, tmp_path: Path) -> None:
    """2 workers parse every map log.json names beside the tables; one no scene uses is
    never waited for, so its damage does not matter (as with 1 worker, which never reads it)."""
    edit(root, "log", lambda logs: logs.append({**logs[0], "token": "unused-log", "location": "x"}))
    (root / "maps" / "expansion" / "x.json").write_text("{")
    one = convert_nuscenes(root, tmp_path / "one", version=VERSION, splits=[SPLIT], progress=False)
    two = convert_nuscenes(
        root,
        tmp_path / "two",
        version=VERSION,
        splits=[SPLIT],
        progress=False,
        config=ConvertConfig(workers=2),
    )
    assert one["shards"] == two["shards"] and one["fingerprint"] == two["fingerprint"]


# ----------------------------------------------------------------------------- CLI


def test_cli_reports_the_error_and_exits_non_zero(
    root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    records = edit(root, "sample_annotation", lambda r: r[0].update(sample_token="nowhere"))
    out = tmp_path / "out"
    monkeypatch.setattr(
        sys,
        "argv",
        ["trajbench", "convert", str(root), "--split", SPLIT, "--out", str(out), "--no-progress"],
    )
    with pytest.raises(SystemExit) as done:
        app()
    assert done.value.code == 2
    err = " ".join(capsys.readouterr().err.split())
    assert (
        "error:" in err and "sample_annotation.json: record 0" in err and records[0]["token"] in err
    )
    assert not out.exists()


def test_cli_unknown_split_exits_non_zero(
    root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(
        sys,
        "argv",
        ["trajbench", "convert", str(root), "--split", "testing", "--out", str(tmp_path / "out")],
    )
    with pytest.raises(SystemExit) as done:
        app()
    assert done.value.code == 2
    assert "unknown split 'testing'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
