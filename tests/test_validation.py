"""No silent wrong data: impossible input, damaged or foreign files, mixed folders.

Every case runs the command line as a user would (``trajbench.cli.app``) and checks the
exit code (2), a one-line message that names the file or record, and that nothing
partial is left (no shard, no manifest, no ``.tmp``). Data: a one-scene synthetic
nuScenes dataroot and small ScenarioNet fixtures.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from scenarionet_fixtures import (  # noqa: E402
    nuscenes_like,
    waymo_scenario,
    write_scenarios,
    write_waymo_scenarios,
)
from shard_fixtures import write_shard_folder  # noqa: E402

from trajbench import schema  # noqa: E402
from trajbench.cli import app  # noqa: E402
from trajbench.converters import common  # noqa: E402
from trajbench.converters.common import conversion as common_conversion  # noqa: E402
from trajbench.converters.scenarionet import load_pickle  # noqa: E402
from trajbench.converters.synthetic import SynthConfig, write_dataroot  # noqa: E402
from trajbench.core.errors import DataError  # noqa: E402
from trajbench.data import ShardDataset  # noqa: E402

VERSION = "v1.0-trainval"
SPLIT = "train_val"  # the one synthetic scene (scene-0061) is in train_val


# ----------------------------------------------------------------------------- helpers


def cli(
    args: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> tuple[int, str]:
    """Run ``trajbench ARGS``; returns (exit code, stderr joined into one line)."""
    monkeypatch.setattr(sys, "argv", ["trajbench", *args])
    capsys.readouterr()
    with pytest.raises(SystemExit) as done:
        app()
    code = done.value.code if isinstance(done.value.code, int) else 1
    err = capsys.readouterr().err
    return code, " ".join(err.split())


def refused(
    args: list[str],
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    *needles: str,
) -> str:
    """The command must exit 2 with every needle in its one ``error:`` line."""
    code, err = cli(args, monkeypatch, capsys)
    assert code == 2, err
    assert err.startswith("error:") and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


def nothing_left(out: Path) -> None:
    left = sorted(out.rglob("*")) if out.exists() else []
    assert not [p for p in left if p.suffix in (".parquet", ".tmp") or p.name == "manifest.json"], (
        left
    )


def convert_args(root: Path, out: Path, *extra: str) -> list[str]:
    return [
        "convert",
        str(root),
        "--version",
        VERSION,
        "--split",
        SPLIT,
        "--out",
        str(out),
        "--no-progress",
        *extra,
    ]


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataroot(tmp_path_factory.mktemp("base"), SynthConfig(scenes=1, seed=11))


@pytest.fixture(scope="module")
def other(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Another dataset (seed 7) of the same shape."""
    return write_dataroot(tmp_path_factory.mktemp("B"), SynthConfig(scenes=1, seed=7))


@pytest.fixture
def root(base: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "dataroot"
    shutil.copytree(base, copy)
    return copy


@pytest.fixture(scope="module")
def converted(base: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The one-scene dataroot converted with 1 scene per shard (read-only: copy it)."""
    out = tmp_path_factory.mktemp("converted") / "shards"
    from trajbench.converters.nuscenes import convert_nuscenes

    convert_nuscenes(base, out, version=VERSION, splits=[SPLIT], progress=False)
    return out


@pytest.fixture
def shards(converted: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "shards"
    shutil.copytree(converted, copy)
    return copy


@pytest.fixture(scope="module")
def scenarionet_three(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three nuScenes-like scenarios with non-nuScenes names (seeded split: train 2, val 1)."""
    folder = tmp_path_factory.mktemp("snet")
    return write_scenarios(folder, [nuscenes_like(f"town-{i}") for i in range(3)])


def ann_table(root: Path) -> list[dict[str, Any]]:
    return json.loads((root / VERSION / "sample_annotation.json").read_text())


def save_ann(root: Path, records: list[dict[str, Any]]) -> None:
    (root / VERSION / "sample_annotation.json").write_text(json.dumps(records))


def target_index(root: Path) -> int:
    entries = json.loads((root / "maps" / "prediction" / "prediction_scenes.json").read_text())
    instance, sample = entries["scene-0061"][0].split("_")
    return next(
        i
        for i, a in enumerate(ann_table(root))
        if a["instance_token"] == instance and a["sample_token"] == sample
    )


def first_shard(root: Path, split: str = SPLIT) -> Path:
    return schema.shard_paths(root, split)[0]


# ----------------------------------------------------------------------------- 1: mixing


def test_shards_carry_fingerprint_and_config(converted: Path) -> None:
    manifest = json.loads((converted / "manifest.json").read_text())
    meta = pq.read_schema(first_shard(converted)).metadata
    assert meta[b"trajbench.fingerprint"].decode() == manifest["fingerprint"]
    assert json.loads(meta[b"trajbench.config"]) == manifest["config"]
    entry = manifest["shards"][SPLIT][0]
    assert entry["sha256"] == schema.file_sha256(first_shard(converted))
    assert entry["rows"] == manifest["splits"][SPLIT]["samples"]


@pytest.mark.parametrize("copy_manifest", [True, False])
def test_copied_folder_without_the_pin_is_refused(
    converted: Path,
    other: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    copy_manifest: bool,
) -> None:
    target = tmp_path / "shB"
    target.mkdir()
    for item in converted.iterdir():  # `cp -r shA/* shB/`: dot-files (the pin) stay behind
        if item.name.startswith(".") or (item.name == "manifest.json" and not copy_manifest):
            continue
        (shutil.copytree if item.is_dir() else shutil.copy)(item, target / item.name)
    before = {p: p.read_bytes() for p in target.rglob("*") if p.is_file()}
    needle = "manifest.json" if copy_manifest else "shard-00000.parquet"
    refused(convert_args(other, target), monkeypatch, capsys, needle, "two datasets never mix")
    assert {p: p.read_bytes() for p in target.rglob("*") if p.is_file()} == before


def test_other_settings_into_the_same_folder_are_refused(
    shards: Path, root: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    (shards / common.PIN_FILE).unlink()
    refused(
        convert_args(root, shards, "--neighbor-radius", "20"), monkeypatch, capsys, "other settings"
    )


# ----------------------------------------------------------------------------- 2: impossible input


def _set_rotation(value: list[float]) -> Callable[[list[dict[str, Any]], int], None]:
    return lambda records, i: records[i].update(rotation=value)


def _self_next(records: list[dict[str, Any]], i: int) -> None:
    records[i]["next"] = records[i]["token"]


def _backward_next(records: list[dict[str, Any]], i: int) -> None:
    following = next(j for j, r in enumerate(records) if r["token"] == records[i]["next"])
    records[following]["next"] = records[i]["token"]  # i -> following -> i: a loop


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (_set_rotation([float("inf"), 0.0, 0.0, 1.0]), "non-finite translation or rotation"),
        (_set_rotation([0.0, 0.0, 0.0, 0.0]), "rotation quaternion has norm 0"),
        (_set_rotation([2.0, 0.0, 0.0, 0.0]), "rotation quaternion has norm 2"),
        (_self_next, "next points to the record itself"),
        (_backward_next, "which is not later"),
        (lambda r, i: r[i].update(translation=[1e20, 5.0, 0.0]), "outside the supported range"),
        (lambda r, i: r[i].update(translation=[1e308, 5.0, 0.0]), "outside the supported range"),
    ],
    ids=[
        "inf-quaternion",
        "zero-quaternion",
        "non-unit-quaternion",
        "next-self",
        "next-loop",
        "1e20",
        "1e308",
    ],
)
def test_impossible_annotation(
    root: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    change: Callable[[list[dict[str, Any]], int], None],
    message: str,
) -> None:
    records = ann_table(root)
    index = target_index(root)
    change(records, index)
    save_ann(root, records)
    out = tmp_path / "out"
    refused(convert_args(root, out), monkeypatch, capsys, "sample_annotation.json: record", message)
    nothing_left(out)
    assert not out.exists()


def test_duplicate_prediction_entry(
    root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    path = root / "maps" / "prediction" / "prediction_scenes.json"
    data = json.loads(path.read_text())
    data["scene-0061"].append(data["scene-0061"][0])
    path.write_text(json.dumps(data))
    out = tmp_path / "out"
    refused(
        convert_args(root, out),
        monkeypatch,
        capsys,
        "prediction_scenes.json",
        data["scene-0061"][0],
        "listed more than once",
    )
    assert not out.exists()


def test_map_node_outside_the_range(
    root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    path = next((root / "maps" / "expansion").glob("*.json"))
    data = json.loads(path.read_text())
    data["node"][0]["x"] = 1e20
    path.write_text(json.dumps(data))
    out = tmp_path / "out"
    refused(
        convert_args(root, out),
        monkeypatch,
        capsys,
        path.name,
        "node[0]",
        "outside the supported range",
    )
    assert not out.exists()


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--lane-resolution", "nan", "lane resolution must be a finite number > 0"),
        ("--lane-resolution", "inf", "lane resolution must be a finite number > 0"),
        ("--neighbor-radius", "-1", "neighbour radius must be a finite number >= 0"),
        ("--neighbor-radius", "nan", "neighbour radius must be a finite number >= 0"),
    ],
)
def test_impossible_option(
    root: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    option: str,
    value: str,
    message: str,
) -> None:
    out = tmp_path / "out"
    refused(convert_args(root, out, option, value), monkeypatch, capsys, message)
    assert not out.exists()


def test_manifest_json_never_holds_nan(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="non-finite number"):
        schema.atomic_write_json(
            tmp_path / "manifest.json", {"radius": float("nan")}, allow_nan=False
        )
    assert list(tmp_path.iterdir()) == []


def test_scenarionet_position_outside_the_range(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    scenarios = [nuscenes_like(f"town-{i}") for i in range(2)]
    scenarios[1]["tracks"]["car"]["state"]["position"][40, 0] = 1e20
    folder = write_scenarios(tmp_path / "snet", scenarios)
    out = tmp_path / "out"
    refused(
        ["convert", str(folder), "--source", "scenarionet", "--out", str(out), "--no-progress"],
        monkeypatch,
        capsys,
        "sd_town-1.pkl: track car: position",
        "outside the supported range",
    )
    assert not out.exists()


# ----------------------------------------------------------------------------- 3: readers


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _foreign(path: Path) -> None:
    pq.write_table(pa.table({"x": [1, 2, 3]}), path)


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (_truncate, "bytes, the manifest says"),
        (lambda p: p.write_bytes(b""), "0 bytes, the manifest says"),
        (_foreign, "the manifest says"),
    ],
    ids=["truncated", "empty", "foreign"],
)
def test_damaged_shard_is_named_by_every_reader(
    shards: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    damage: Callable[[Path], None],
    message: str,
) -> None:
    shard = first_shard(shards)
    damage(shard)
    refused(["inspect", str(shards)], monkeypatch, capsys, str(shard), message)
    with pytest.raises(DataError, match="shard-00000.parquet"):
        ShardDataset(shards, SPLIT)
    # without the manifest's sizes the footer itself is checked
    manifest = json.loads((shards / "manifest.json").read_text())
    manifest.pop("shards")
    (shards / "manifest.json").write_text(json.dumps(manifest))
    err = refused(["inspect", str(shards)], monkeypatch, capsys, str(shard))
    assert (
        "not a readable Parquet shard" in err
        or "not a trajbench shard" in err
        or "schema version" in err
    )


def test_row_count_from_footers_is_checked(shards: Path) -> None:
    assert (
        schema.split_row_count(shards, SPLIT)
        == schema.read_manifest(shards)["splits"][SPLIT]["samples"]
    )
    _truncate(first_shard(shards))
    with pytest.raises(DataError, match="shard-00000.parquet"):
        schema.split_row_count(shards, SPLIT)


@pytest.mark.parametrize("name", ["manifest.json"])
def test_truncated_manifest(
    shards: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    name: str,
) -> None:
    _truncate(shards / name)
    refused(["inspect", str(shards)], monkeypatch, capsys, str(shards / name), "not valid JSON")
    refused(
        ["train", "--shards", str(shards), "--out", str(tmp_path / "run"), "--quiet"],
        monkeypatch,
        capsys,
        str(shards / name),
        "not valid JSON",
    )
    with pytest.raises(DataError, match="manifest.json: the manifest is not valid JSON"):
        ShardDataset(shards, SPLIT)


def test_truncated_json_reader_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "config.json"
    path.write_text('{"run": {"k": 5')
    with pytest.raises(DataError, match=r"config\.json: the run config is not valid JSON"):
        schema.read_json(path, "run config")


def test_nan_rows_are_refused_on_load(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write_shard_folder(tmp_path / "fx", {"mini_train": 4, "mini_val": 2}, with_maps=False)
    shard = root / "mini_train" / "shard-00000.parquet"
    table = pq.read_table(shard)
    future = table.column("target_future").to_pylist()
    future[2][5] = float("nan")
    table = table.set_column(
        table.schema.get_field_index("target_future"),
        "target_future",
        pa.array(future, type=pa.list_(pa.float32())),
    )
    pq.write_table(table, shard)
    sample = table.column("sample_id")[2].as_py()
    refused(
        ["inspect", str(root)],
        monkeypatch,
        capsys,
        str(shard),
        f"row 2 (sample {sample})",
        "target_future",
    )
    with pytest.raises(DataError, match="non-finite value in target_future"):
        ShardDataset(root, "mini_train")


def test_deleted_shard_is_an_error(
    scenarionet_three: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "out"
    code, err = cli(
        [
            "convert",
            str(scenarionet_three),
            "--source",
            "scenarionet",
            "--out",
            str(out),
            "--scenes-per-shard",
            "1",
            "--no-progress",
        ],
        monkeypatch,
        capsys,
    )
    assert code == 0, err
    assert len(schema.shard_paths(out, "train")) == 2
    (out / "train" / "shard-00001.parquet").unlink()
    refused(
        ["inspect", str(out)],
        monkeypatch,
        capsys,
        "shard-00001.parquet",
        "listed in",
        "are missing",
    )
    with pytest.raises(DataError, match="are missing"):
        ShardDataset(out, "train")
    # an older manifest without the shard list: the counts still catch it
    manifest = json.loads((out / "manifest.json").read_text())
    manifest.pop("shards")
    (out / "manifest.json").write_text(json.dumps(manifest))
    refused(["inspect", str(out)], monkeypatch, capsys, "1 shard(s)", "says 2")


def test_verify_checks_every_byte(
    shards: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(sys, "argv", ["trajbench", "inspect", str(shards), "--verify"])
    with pytest.raises(SystemExit) as done:
        app()
    assert done.value.code == 0
    assert "verified 1 shard(s)" in capsys.readouterr().out
    shard = first_shard(shards)
    data = bytearray(shard.read_bytes())
    data[len(data) // 3] ^= 0x01  # a bit flip: same size, same footer
    shard.write_bytes(bytes(data))
    refused(
        ["inspect", str(shards), "--verify"], monkeypatch, capsys, str(shard), "sha256", "differs"
    )


# ----------------------------------------------------------------------------- 4: resume


@pytest.mark.parametrize("damage", ["truncate", "bitflip"])
def test_resume_rewrites_a_damaged_shard_and_removes_stale_tmp(
    base: Path,
    shards: Path,
    converted: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    damage: str,
) -> None:
    shard = first_shard(shards)
    good = shard.read_bytes()
    if damage == "truncate":
        _truncate(shard)
    else:
        data = bytearray(good)
        data[len(data) // 3] ^= 0x01
        shard.write_bytes(bytes(data))
    stale = [shards / SPLIT / ".shard-00001.parquet.abc123.tmp", shards / ".manifest.json.xyz.tmp"]
    for path in stale:
        path.write_bytes(b"half")
    (
        shards / "manifest.json"
    ).unlink() if damage == "truncate" else None  # killed before the manifest
    code, err = cli(convert_args(base, shards), monkeypatch, capsys)
    assert code == 0, err
    assert shard.read_bytes() == good
    assert not any(p.exists() for p in stale)
    assert json.loads((shards / "manifest.json").read_text()) == json.loads(
        (converted / "manifest.json").read_text()
    )


# ----------------------------------------------------------------------------- 6: markup


@pytest.mark.parametrize("name", ["x[/old]", "y[red]z", "[bold]w"])
def test_paths_with_brackets_are_printed_as_they_are(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], name: str
) -> None:
    folder = tmp_path / name
    folder.mkdir(parents=True)
    refused(
        ["convert", str(folder), "--out", str(tmp_path / "o"), "--no-progress"],
        monkeypatch,
        capsys,
        f"{folder / VERSION}: no such folder",
    )


def test_values_in_brackets_are_printed_as_they_are(
    root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    records = ann_table(root)
    index = target_index(root)
    records[index]["translation"] = [float("nan"), 1472.8, 0.0]
    save_ann(root, records)
    refused(convert_args(root, tmp_path / "o"), monkeypatch, capsys, "(x, y = [nan, 1472.8]")


# ----------------------------------------------------------------------------- 7: OS errors


def test_out_that_is_a_file(
    root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    out.write_text("keep me")
    refused(
        convert_args(root, out),
        monkeypatch,
        capsys,
        f"{out}: the output path exists and is not a folder",
    )
    assert out.read_text() == "keep me"


def test_train_out_under_a_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    data = write_shard_folder(tmp_path / "fx", {"mini_train": 4, "mini_val": 2}, with_maps=False)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    err = refused(
        [
            "train",
            "--shards",
            str(data),
            "--out",
            str(blocker / "run"),
            "--quiet",
            "--model",
            "lstm",
            "--steps",
            "1",
            "--batch-size",
            "2",
        ],
        monkeypatch,
        capsys,
        str(blocker),
    )
    assert len(err) < 400


def test_unwritable_out(
    root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A read-only --out (simulated: the test runs as root, which ignores mode bits)."""
    real = tempfile.mkstemp

    def read_only(*args: Any, **kwargs: Any) -> Any:
        directory = kwargs.get("dir")
        if directory is not None and Path(directory).is_relative_to(tmp_path / "out"):
            raise PermissionError(13, "Permission denied", str(directory))
        return real(*args, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    out = tmp_path / "out"
    refused(convert_args(root, out), monkeypatch, capsys, f"{out}: Permission denied")
    assert not out.exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_read_only_parent(
    root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    parent = tmp_path / "ro"
    parent.mkdir()
    parent.chmod(0o555)
    try:
        refused(convert_args(root, parent / "out"), monkeypatch, capsys, "Permission denied")
        assert list(parent.iterdir()) == []
    finally:
        parent.chmod(0o755)


def test_file_size_limit(root: Path, tmp_path: Path) -> None:
    """`ulimit -f` (a full disk's stand-in) in a subprocess: one line, exit 2, nothing left."""
    out = tmp_path / "out"
    command = " ".join(
        [
            f"ulimit -f 8; exec {sys.executable} -m trajbench",
            *(f"'{a}'" for a in convert_args(root, out)),
        ]
    )
    done = subprocess.run(["bash", "-c", command], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    err = " ".join(done.stderr.split())
    assert err.startswith("error:") and "File too large" in err and "shard-00000.parquet" in err, (
        err
    )
    assert "Traceback" not in err
    assert not out.exists()


# ----------------------------------------------------------------------------- 8: commit point, unpickler


def test_manifest_is_written_after_the_maps(
    root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def broken(*args: Any, **kwargs: Any) -> None:
        raise OSError(28, "No space left on device", "maps/x.drivable.wkb")

    monkeypatch.setattr(common_conversion, "write_drivable_area", broken)
    out = tmp_path / "out"
    refused(convert_args(root, out), monkeypatch, capsys, "No space left on device")
    assert not (out / "manifest.json").exists()


HOSTILE_ALLOCATIONS = {
    "bytearray": b"cbuiltins\nbytearray\n(J\x00\x00\x00\x40tR.",
    "bytes": b"c__builtin__\nbytes\n(J\x00\x00\x00\x40tR.",
    "ndarray": b"cnumpy\nndarray\n((J\x00\x00\x00\x40tVf8\ntR.",
    "reconstruct": b"cnumpy.core.multiarray\n_reconstruct\n(cnumpy\nndarray\n(J\x00\x00\x00\x40tVf8\ntR.",
    "scalar": b"cnumpy.core.multiarray\nscalar\n(cnumpy\ndtype\n(VV2000000000\ntRC\x00tR.",
}


@pytest.mark.parametrize("name", sorted(HOSTILE_ALLOCATIONS))
def test_unpickler_caps_allocations(tmp_path: Path, name: str) -> None:
    path = tmp_path / f"{name}.pkl"
    path.write_bytes(HOSTILE_ALLOCATIONS[name])
    with pytest.raises(DataError, match=rf"{name}\.pkl: refused to allocate"):
        load_pickle(path)


def test_unpickler_refuses_other_codecs(tmp_path: Path) -> None:
    path = tmp_path / "codec.pkl"
    path.write_bytes(b"c_codecs\nencode\n(Vabc\nVrot13\ntR.")
    with pytest.raises(DataError, match=r"codec\.pkl: refused _codecs\.encode"):
        load_pickle(path)


def test_unpickler_still_reads_every_protocol(tmp_path: Path) -> None:
    value: dict[str, Any] = {
        "a": np.arange(6.0).reshape(3, 2),
        "b": bytearray(b"xy"),
        "c": b"z",
        "d": np.float32(1.5),
        "e": {1, 2},
        "f": np.array([None, {"k": 1}], dtype=object),
    }
    for protocol in range(5):
        path = tmp_path / f"p{protocol}.pkl"
        path.write_bytes(pickle.dumps(value, protocol=protocol))
        loaded = load_pickle(path)
        assert type(loaded["a"]) is np.ndarray and np.array_equal(loaded["a"], value["a"])
        assert loaded["b"] == value["b"] and loaded["c"] == b"z" and loaded["d"] == np.float32(1.5)
        assert loaded["e"] == {1, 2} and loaded["f"][1] == {"k": 1}


# ----------------------------------------------------------------------------- one folder as one split


@pytest.fixture(scope="module")
def waymo_test(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = write_waymo_scenarios(tmp_path_factory.mktemp("waymo"), [waymo_scenario()])
    out = tmp_path_factory.mktemp("waymo-out") / "shards"
    from trajbench.converters.common import ConvertConfig
    from trajbench.converters.scenarionet import convert_scenarionet

    convert_scenarionet(
        folder, out, ConvertConfig(), split_mode="single", splits=["test"], progress=False
    )
    return out


def test_single_split_of_a_waymo_scenario(waymo_test: Path) -> None:
    manifest = schema.read_manifest(waymo_test)
    assert sorted(manifest["splits"]) == ["test"]
    assert manifest["split"]["mode"] == "every scene in one split 'test'"
    assert manifest["scenarionet"]["datasets"] == ["waymo"]
    table = schema.read_split(waymo_test, "test")
    # track 8 appears at step 10; 10 Hz, 91 steps: keyframes 10..30 have a full 6 s future
    assert table.column("split").to_pylist() == ["test"] * 5
    assert sorted(set(table.column("instance_token").to_pylist())) == ["8"]
    assert table.column("location").to_pylist()[0] == "waymo-5f1b4a8c2d9e7a31"


@pytest.mark.parametrize("split", [None, "all", "bad name"])
def test_single_split_needs_one_name(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    split: str | None,
) -> None:
    folder = write_waymo_scenarios(tmp_path / "w", [waymo_scenario()])
    out = tmp_path / "out"
    args = [
        "convert",
        str(folder),
        "--source",
        "scenarionet",
        "--split-mode",
        "single",
        "--out",
        str(out),
        "--no-progress",
    ]
    refused([*args, *(["--split", split] if split else [])], monkeypatch, capsys, "split")
    assert not out.exists()


def test_evaluate_a_trained_run_on_a_single_split(
    waymo_test: Path,
    scenarionet_three: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    train_shards = tmp_path / "train-shards"
    code, err = cli(
        [
            "convert",
            str(scenarionet_three),
            "--source",
            "scenarionet",
            "--out",
            str(train_shards),
            "--no-progress",
        ],
        monkeypatch,
        capsys,
    )
    assert code == 0, err
    run = tmp_path / "run"
    code, err = cli(
        [
            "train",
            "--shards",
            str(train_shards),
            "--out",
            str(run),
            "--model",
            "lstm",
            "--steps",
            "2",
            "--quiet",
        ],
        monkeypatch,
        capsys,
    )
    assert code == 0, err
    code, err = cli(
        ["evaluate", "--run", str(run), "--split", "test", "--shards", str(waymo_test)],
        monkeypatch,
        capsys,
    )
    assert code == 0, err
    metrics = json.loads((run / "metrics_test_best.json").read_text())
    assert metrics["num_samples"] == 5


def test_assign_splits_single_mode() -> None:
    from trajbench.converters.scenarionet import assign_splits

    result, info = assign_splits(["b", "a"], ["v1.2"], "single", single_split="test")
    assert result == {"a": "test", "b": "test"} and info["split_name"] == "test"
    with pytest.raises(Exception, match="needs one split name"):
        assign_splits(["a"], [], "single", single_split=None)
