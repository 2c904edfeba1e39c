"""Hostile nuScenes dataroots: one edit each to a 3-scene `trajbench synth` dataroot.

Each case breaks one thing (a table, a map, the prediction split) and converts
``train_val``: exit 2, one line naming the file and the record, nothing written (``--out``
does not exist afterwards, the working directory stays empty). Groups: path traversal
(1), wrong types and deep nesting (2), sizes (3), duplicate keys (4), messages (5),
partial output (6), special files (12).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from attack_fixtures import VERSION, Sandbox, make_dataroot, nuscenes_args, refused, run_cli

from trajbench.converters.nuscenes import read_tables


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_dataroot(tmp_path_factory.mktemp("dataroot"))


def table_path(root: Path, name: str) -> Path:
    return root / VERSION / f"{name}.json"


def edit_json(path: Path, change: Callable[[Any], Any]) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def edit_table(name: str, change: Callable[[list[dict[str, Any]]], Any]) -> Callable[[Path], None]:
    return lambda root: edit_json(table_path(root, name), change)


def edit_maps(change: Callable[[dict[str, Any]], Any]) -> Callable[[Path], None]:
    def apply(root: Path) -> None:
        for path in sorted((root / "maps" / "expansion").glob("*.json")):
            edit_json(path, change)

    return apply


def replace_text(relative: str, change: Callable[[str], str]) -> Callable[[Path], None]:
    def apply(root: Path) -> None:
        path = root / relative
        path.write_text(change(path.read_text()))

    return apply


def _set_location(value: str) -> Callable[[Path], None]:
    return edit_table("log", lambda logs: [log.__setitem__("location", value) for log in logs])


def _first_drivable_polygon(data: dict[str, Any]) -> dict[str, Any]:
    token = data["drivable_area"][0]["polygon_tokens"][0]
    return next(p for p in data["polygon"] if p["token"] == token)


def _long_arcline(data: dict[str, Any]) -> None:
    first = next(iter(data["arcline_path_3"].values()))
    first[0]["segment_length"] = [3e7, 0.0, 0.0]


NESTED = "[" * 100_000 + "]" * 100_000
PREDICTION = "maps/prediction/prediction_scenes.json"
CASES: dict[str, tuple[Callable[[Path], None], tuple[str, ...]]] = {
    # 1 path traversal through log.json's location (it names maps/<location>.drivable.wkb)
    "location-relative": (
        _set_location("../../ESCAPED"),
        ("log.json: record 0", "'../../ESCAPED'"),
    ),
    "location-absolute": (_set_location("/tmp/ESCAPED"), ("log.json: record 0", "location")),
    # 6 a location too long for a file name: refused before the first shard is written
    "location-too-long": (_set_location("x" * 300), ("log.json: record 0", "at most 100")),
    # 2 wrong types
    "map-lane-token-list": (
        edit_maps(lambda d: d["lane"][0].__setitem__("token", ["x"])),
        ("lane[0]", "token must be a string"),
    ),
    "map-holes-int": (
        edit_maps(lambda d: _first_drivable_polygon(d).__setitem__("holes", 5)),
        ("holes must be a list",),
    ),
    "map-polygon-tokens-int": (
        edit_maps(lambda d: d["drivable_area"][0].__setitem__("polygon_tokens", 5)),
        ("drivable_area[0]", "polygon_tokens"),
    ),
    "map-incoming-strings": (
        edit_maps(lambda d: next(iter(d["connectivity"].values())).__setitem__("incoming", [5])),
        ("incoming must be a list of tokens",),
    ),
    "timestamp-float": (
        edit_table("sample", lambda r: r[0].__setitem__("timestamp", 1.5)),
        ("sample.json: record 0", "integer"),
    ),
    # 2 nesting deeper than the parser follows, in each JSON input of a conversion
    "nested-sample": (replace_text(f"{VERSION}/sample.json", lambda t: NESTED), ("sample.json",)),
    "nested-map": (
        replace_text("maps/expansion/boston-seaport.json", lambda t: NESTED),
        ("boston-seaport.json", "nests too deeply"),
    ),
    "nested-prediction": (replace_text(PREDICTION, lambda t: NESTED), ("prediction_scenes.json",)),
    # 3 a size from the input bounded before allocating
    "arcline-3e7-m": (edit_maps(_long_arcline), ("limit of 10000000 per map",)),
    # 4 duplicate keys: which value is meant is ambiguous
    "prediction-duplicate-scene": (
        replace_text(PREDICTION, lambda t: '{"scene-0103": [], ' + t.lstrip()[1:]),
        ("prediction_scenes.json", "duplicate key 'scene-0103'"),
    ),
    "sample-duplicate-key": (
        replace_text(
            f"{VERSION}/sample.json",
            lambda t: t.replace('"timestamp"', '"scene_token": "x", "timestamp"', 1),
        ),
        ("sample.json: record 0", "'scene_token' appears twice"),
    ),
    "map-duplicate-key": (
        replace_text(
            "maps/expansion/boston-seaport.json", lambda t: '{"lane": [], ' + t.lstrip()[1:]
        ),
        ("boston-seaport.json", "duplicate key 'lane'"),
    ),
    # 5 a field holding a JSON object is named as such
    "field-object": (
        edit_table("sample", lambda r: r[1].__setitem__("scene_token", {"token": "x"})),
        ("sample.json: record 1", "'scene_token'", "JSON object"),
    ),
    "token-object": (
        edit_table("category", lambda r: r[2].__setitem__("token", {"a": 1})),
        ("category.json: record 2", "'token'", "JSON object"),
    ),
    "escape-codes": (
        edit_table("sample", lambda r: r[0].__setitem__("timestamp", "\x1b]0;PWNED\x07")),
        ("sample.json: record 0", "\\x1b]0;PWNED\\x07"),
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_one_edit_is_refused_and_nothing_is_written(
    case: str,
    base: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    edit, needles = CASES[case]
    root = tmp_path / "dataroot"
    shutil.copytree(base, root)
    edit(root)
    out = tmp_path / "out"
    sandbox = Sandbox(tmp_path, monkeypatch)
    refused(nuscenes_args(root, out), monkeypatch, capsys, *needles)
    sandbox.check()
    assert not out.exists()


def test_a_nested_object_in_a_field_not_read_is_accepted(base: Path, tmp_path: Path) -> None:
    """Only the fields a table is read for are checked; an object elsewhere is no error
    and leaves the columns as they were."""
    root = tmp_path / "dataroot"
    shutil.copytree(base, root)
    plain = read_tables(root, VERSION)
    edit_table("sample", lambda r: r[0].__setitem__("extra", {"token": "t", "x": {"y": 1}}))(root)
    again = read_tables(root, VERSION)
    assert again.sample_token == plain.sample_token
    assert (again.sample_time == plain.sample_time).all()


def test_a_fifo_or_device_as_a_table_is_not_read(
    base: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    for name, make in (
        ("sample", lambda p: os.mkfifo(p)),
        ("scene", lambda p: p.symlink_to("/dev/zero")),
    ):
        root = tmp_path / f"dataroot-{name}"
        shutil.copytree(base, root)
        table_path(root, name).unlink()
        make(table_path(root, name))
        refused(
            nuscenes_args(root, tmp_path / "out"),
            monkeypatch,
            capsys,
            f"{name}.json",
            "regular file",
        )
    prediction = tmp_path / "dataroot-sample" / PREDICTION
    prediction.unlink()
    os.mkfifo(prediction)
    code, err = run_cli(
        nuscenes_args(tmp_path / "dataroot-sample", tmp_path / "out"), monkeypatch, capsys
    )
    assert code == 2 and "regular file" in err
