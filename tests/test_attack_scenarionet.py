"""Hostile ScenarioNet scenarios: one edit each to a 3-scene export, refused cleanly.

Each case edits the first scenario of the export and converts it: the CLI exits 2 with
one line naming the file and the record, nothing is written anywhere (``--out`` does not
exist afterwards, the working directory stays empty) and nothing that was there is
removed. Groups: path traversal (1), wrong types (2), sizes (3), wrong data that would
convert with exit 0 (4), messages (5), special files (12).
"""

from __future__ import annotations

import math
import os
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from attack_fixtures import (
    FIRST_SCENE,
    Sandbox,
    convert_args,
    edited_scenarionet,
    first_lane,
    first_track,
    make_dataroot,
    make_scenarionet,
    refused,
    run_cli,
)

from trajbench.converters.scenarionet.unpickler import load_pickle


@pytest.fixture(scope="module")
def export(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = make_dataroot(tmp_path_factory.mktemp("dataroot"))
    return make_scenarionet(root, tmp_path_factory.mktemp("export") / "sn")


def _set_meta(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    return lambda s: s["metadata"].__setitem__(key, value)


def _lane(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    return lambda s: first_lane(s).__setitem__(key, value)


def _duplicate_track_as_bytes(s: dict[str, Any]) -> None:
    oid = sorted(s["tracks"])[0]
    s["tracks"][oid.encode()] = s["tracks"][oid]


def _self_entry(s: dict[str, Any]) -> None:
    features = s["map_features"]
    token = next(
        k for k in sorted(features) if str(features[k].get("type", "")).startswith("LANE_")
    )
    features[token]["entry_lanes"] = [token]


def _reverse_stamps(s: dict[str, Any]) -> None:
    s["metadata"]["nuscenes_sample_timestamps"] = s["metadata"]["nuscenes_sample_timestamps"][::-1]


def _duplicate_tokens(s: dict[str, Any]) -> None:
    tokens = s["metadata"]["nuscenes_sample_tokens"]
    s["metadata"]["nuscenes_sample_tokens"] = [tokens[0]] * len(tokens)


def _nan_ts(s: dict[str, Any]) -> None:
    s["metadata"]["ts"] = s["metadata"]["ts"].astype(float).copy()
    s["metadata"]["ts"][3] = math.nan


def _complex_position(s: dict[str, Any]) -> None:
    state = first_track(s)["state"]
    state["position"] = state["position"].astype(complex)


def _long_lanes(s: dict[str, Any]) -> None:
    for i in range(200):  # 200 two-point lanes of 198 km: 40 million points at 1 m
        s["map_features"][f"long{i}"] = {
            "type": "LANE_SURFACE_STREET",
            "polyline": np.array([[-99_000.0, float(i)], [99_000.0, float(i)]]),
        }


def _shared_lists(s: dict[str, Any]) -> None:
    level: Any = [0.0] * 100  # 100^4 values from a few hundred bytes of pickle
    for _ in range(3):
        level = [level] * 100
    first_lane(s)["polyline"] = level


CASES: dict[str, tuple[Callable[[dict[str, Any]], Any], tuple[str, ...]]] = {
    # 1 path traversal: a name from the input that would become a file name
    "map-relative": (_set_meta("map", "../../ESCAPED"), ("metadata.map", "'../../ESCAPED'")),
    "map-absolute": (_set_meta("map", "/tmp/ESCAPED"), ("metadata.map", "cannot name a file")),
    "map-hidden": (_set_meta("map", ".hidden"), ("metadata.map",)),
    "map-nested": (_set_meta("map", "a/b"), ("metadata.map",)),
    "map-not-text": (_set_meta("map", ["boston"]), ("metadata.map", "expected text")),
    "map-too-long": (_set_meta("map", "x" * 300), ("metadata.map", "at most 100")),
    # 2 wrong types
    "tokens-int": (_set_meta("nuscenes_sample_tokens", 5), ("nuscenes_sample_tokens", "list")),
    "ts-strings": (_set_meta("ts", ["x"]), ("metadata.ts", "real numeric array")),
    "polygon-int": (_lane("polygon", 5), ("polygon", "shape")),
    "entry-int": (_lane("entry_lanes", 7), ("entry_lanes", "list of lane ids")),
    "width-inf": (_lane("width", np.full((10, 2), np.inf)), ("width", "finite")),
    "length-float": (lambda s: s.__setitem__("length", 19.5), ("length must be an integer",)),
    "length-huge": (lambda s: s.__setitem__("length", 10**12), ("length must be in",)),
    "sample-rate-text": (_set_meta("sample_rate", "0.1"), ("sample_rate",)),
    "synthetic-text": (_set_meta("synthetic", "no"), ("metadata.synthetic",)),
    "track-type-list": (lambda s: first_track(s).__setitem__("type", ["VEHICLE"]), ("type",)),
    # 3 sizes derived from the input
    "long-lanes": (_long_lanes, ("resample to more than", "limit per scenario")),
    "shared-lists": (_shared_lists, ("shared references expanded", "the limit")),
    # 4 wrong data that converted with exit 0
    "ts-nan": (_nan_ts, ("metadata.ts[3]", "finite")),
    "sample-rate-nan": (_set_meta("sample_rate", math.nan), ("sample_rate nan",)),
    "tokens-duplicate": (_duplicate_tokens, ("nuscenes_sample_tokens holds", "twice")),
    "stamps-reversed": (_reverse_stamps, ("nuscenes_sample_timestamps[1]", "forward")),
    "stamps-negative": (
        lambda s: s["metadata"]["nuscenes_sample_timestamps"].__setitem__(0, -5),
        ("nuscenes_sample_timestamps[0]",),
    ),
    "track-id-and-bytes": (_duplicate_track_as_bytes, ("track id", "appears twice")),
    "sdc-unknown": (_set_meta("sdc_id", "nobody"), ("sdc_id 'nobody' names no track",)),
    "position-complex": (_complex_position, ("position", "complex")),
    "entry-string": (_lane("entry_lanes", "abc"), ("entry_lanes must be a list",)),
    "entry-self": (_self_entry, ("entry_lanes names the lane itself",)),
    "valid-nan": (
        lambda s: first_track(s)["state"].__setitem__(
            "valid", np.full(len(first_track(s)["state"]["valid"]), np.nan)
        ),
        ("valid holds a non-finite value",),
    ),
    # 5 messages: control characters from the input come out escaped
    "map-escape-codes": (_set_meta("map", "\x1b]0;PWNED\x07\x1b[2J"), ("\\x1b]0;PWNED\\x07",)),
    "track-escape-codes": (
        lambda s: s["tracks"].__setitem__(
            "\x1b]0;PWNED\x07\x1b[2J", {"type": "VEHICLE", "state": {"position": 5}}
        ),
        ("track \\x1b]0;PWNED\\x07\\x1b[2J",),
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_one_edit_is_refused_and_nothing_is_written(
    case: str,
    export: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    edit, needles = CASES[case]
    source = edited_scenarionet(export, tmp_path / "sn", edit)
    out = tmp_path / "out"
    sandbox = Sandbox(tmp_path, monkeypatch)
    refused(convert_args(source, out), monkeypatch, capsys, FIRST_SCENE, *needles)
    sandbox.check()  # not even --out: nothing partial
    assert not out.exists()


def test_mapping_folders_outside_the_dataset_are_refused(
    export: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    for i, folder in enumerate(["/etc", "../elsewhere", "a/../../b"]):
        source = tmp_path / f"sn{i}"
        edited_scenarionet(export, source, lambda s: None)
        mapping = load_pickle(source / "dataset_mapping.pkl")
        mapping[FIRST_SCENE] = folder
        (source / "dataset_mapping.pkl").write_bytes(pickle.dumps(mapping))
        sandbox = Sandbox(tmp_path, monkeypatch)
        refused(convert_args(source, tmp_path / "out"), monkeypatch, capsys, "dataset_mapping.pkl")
        sandbox.check()
    summary_source = tmp_path / "sn-summary"
    edited_scenarionet(export, summary_source, lambda s: None)
    summary = load_pickle(summary_source / "dataset_summary.pkl")
    summary["/etc/passwd"] = {}
    (summary_source / "dataset_summary.pkl").write_bytes(pickle.dumps(summary))
    refused(convert_args(summary_source, tmp_path / "out"), monkeypatch, capsys, "'/etc/passwd'")


def test_special_files_are_not_read(
    export: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A FIFO (it would block the read for ever) or a symlink to /dev/zero (a read without
    end) named *.pkl is refused before it is read; so is one named in the summary."""
    for name, make in (
        ("fifo.pkl", lambda p: os.mkfifo(p)),
        ("zero.pkl", lambda p: p.symlink_to("/dev/zero")),
    ):
        source = tmp_path / name.replace(".", "-")
        source.mkdir()
        for pickle_file in export.glob("sd_*.pkl"):
            (source / pickle_file.name).write_bytes(pickle_file.read_bytes())
        make(source / name)
        err = refused(convert_args(source, tmp_path / "out"), monkeypatch, capsys, name)
        assert "not a regular file" in err
    summary_source = tmp_path / "summary-fifo"
    edited_scenarionet(export, summary_source, lambda s: None)
    (summary_source / FIRST_SCENE).unlink()
    os.mkfifo(summary_source / FIRST_SCENE)
    refused(convert_args(summary_source, tmp_path / "out"), monkeypatch, capsys, "regular file")


def test_a_protocol_5_pickle_converts(
    export: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """numpy pickles arrays with protocol 5 as ``_frombuffer``: allowed, the same arrays."""
    source = tmp_path / "sn5"
    source.mkdir()
    original = load_pickle(export / FIRST_SCENE)
    (source / FIRST_SCENE).write_bytes(pickle.dumps(original, protocol=5))
    assert b"_frombuffer" in (source / FIRST_SCENE).read_bytes()
    again = load_pickle(source / FIRST_SCENE)
    for oid, track in original["tracks"].items():
        for key, values in track["state"].items():
            np.testing.assert_array_equal(again["tracks"][oid]["state"][key], values)
    args = convert_args(source, tmp_path / "out5", "--split-mode", "single", "--split", "test")
    code, err = run_cli(args, monkeypatch, capsys)
    assert code == 0, err
    assert (tmp_path / "out5" / "test" / "shard-00000.parquet").is_file()


def test_resolution_and_segment_bounds(
    export: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Sizes from options are bounded before anything is allocated or written."""
    out = tmp_path / "out"
    sandbox = Sandbox(tmp_path, monkeypatch)
    refused(convert_args(export, out, "--lane-resolution", "1e-5"), monkeypatch, capsys, "0.01 m")
    refused(
        convert_args(export, out, "--lane-segment-points", "100000000"),
        monkeypatch,
        capsys,
        "2..1000",
    )
    sandbox.check()
    assert not out.exists()
