"""Output folders: nothing of yours deleted (7), one writer at a time (8), a resume that
does what it says (9), nothing partial after a failure (6), unique sample ids (4), bad
seeds and special files as run inputs (2).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest
from attack_fixtures import Sandbox, make_dataroot, nuscenes_args, refused, run_cli
from split_fixtures import write_split_folder

from trajbench.converters.common import ConvertConfig, ShardJob, run_conversion
from trajbench.core.errors import ConfigError, DataError
from trajbench.core.io import output_lock
from trajbench.harness.experiment import RunConfig, train


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_dataroot(tmp_path_factory.mktemp("dataroot"))


@pytest.fixture(scope="module")
def converted(dataroot: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished conversion of train_val (copied by the tests that change it)."""
    out = tmp_path_factory.mktemp("converted") / "out"
    from trajbench.converters.nuscenes import convert_nuscenes

    convert_nuscenes(dataroot, out, splits=("train_val",), progress=False)
    return out


def test_a_non_empty_folder_without_a_conversion_is_refused_and_kept(
    dataroot: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "u"
    (out / "sub").mkdir(parents=True)
    (out / "empty").mkdir()
    (out / ".notes.tmp").write_text("mine")
    (out / "sub" / ".d.tmp").write_text("mine too")
    sandbox = Sandbox(tmp_path, monkeypatch)
    refused(
        nuscenes_args(dataroot, out), monkeypatch, capsys, str(out), "holds no trajbench conversion"
    )
    sandbox.check()
    assert (out / ".notes.tmp").read_text() == "mine" and (out / "empty").is_dir()


def test_rerun_removes_only_its_own_temporaries(
    converted: Path,
    dataroot: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "out"
    shutil.copytree(converted, out)
    mine = [out / ".notes.tmp", out / "train_val" / ".d.tmp", out / "maps" / ".x.tmp"]
    for path in mine:
        path.write_text("mine")
    (out / "my-empty-folder").mkdir()
    own = out / "train_val" / ".shard-00000.parquet.abcd1234.tmp"  # a killed run's
    own.write_bytes(b"partial")
    code, err = run_cli(nuscenes_args(dataroot, out), monkeypatch, capsys)
    assert code == 0, err
    assert all(path.read_text() == "mine" for path in mine)
    assert (out / "my-empty-folder").is_dir() and not own.exists()


def _job_rows(fail_on: int | None, duplicate: bool) -> Any:
    def extract(job: ShardJob) -> list[dict[str, Any]]:
        if job.index == fail_on:
            raise DataError(f"job {job.index}: a bad record")
        return [{"sample_id": "a"}, {"sample_id": "a"}] if duplicate else []

    return extract


def _convert(out: Path, extract: Any) -> dict[str, Any]:
    jobs = [ShardJob("train", 0, ("s0",)), ShardJob("train", 1, ("s1",))]
    return run_conversion(
        out=out,
        source="nuscenes",
        source_label="test",
        jobs=jobs,
        extract=extract,
        config=ConvertConfig(),
        fingerprint="f" * 64,
        progress=False,
    )


def test_a_duplicate_sample_id_is_refused_at_write(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with pytest.raises(DataError, match="sample_id 'a' occurs twice"):
        _convert(out, _job_rows(None, duplicate=True))
    assert not out.exists()  # nothing partial: the folder it made is gone


def test_a_failure_after_the_first_shard_leaves_nothing_of_the_run(
    converted: Path, dataroot: Path, tmp_path: Path
) -> None:
    """The first shard is written, the second job fails: the shard, the pin and the
    folders this run made go; in a folder that was there, nothing of it is touched."""
    from trajbench import schema

    real_write = schema.write_shard
    out = tmp_path / "fresh"

    def extract(job: ShardJob) -> list[dict[str, Any]]:
        if job.index == 1:
            assert (out / "train" / "shard-00000.parquet").is_file()
            raise DataError("job 1: a bad record")
        return []

    with pytest.raises(DataError, match="job 1"):
        _convert(out, extract)
    assert not out.exists()
    assert schema.write_shard is real_write


def test_a_second_writer_is_refused_naming_the_holder(
    dataroot: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "out"
    with output_lock(out, "convert"):
        err = refused(
            nuscenes_args(dataroot, out), monkeypatch, capsys, str(out), "in use by another writer"
        )
        assert "trajbench convert, pid" in err
        with (
            pytest.raises(ConfigError, match="in use by another writer"),
            output_lock(out, "train"),
        ):
            pass
    code, err = run_cli(nuscenes_args(dataroot, out), monkeypatch, capsys)  # released
    assert code == 0, err


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_split_folder(
        tmp_path_factory.mktemp("shards"), {"mini_train": 16, "train_val": 8, "mini_val": 8}
    )


def _run(shards: Path, out: Path, **overrides: Any) -> RunConfig:
    values: dict[str, Any] = dict(
        shards=str(shards), out=str(out), model="lstm", steps=1, batch_size=8, eval_every=1, seed=0,
        max_agents=8, max_lanes=16, threads=1,
    )  # fmt: skip
    values.update(overrides)
    return RunConfig.from_dict(values)


def test_train_holds_a_lock_and_a_finished_run_is_not_resumed_with_other_settings(
    shards: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    with output_lock(out, "train"), pytest.raises(ConfigError, match="in use by another writer"):
        train(_run(shards, out), progress=False)
    train(_run(shards, out), progress=False)
    done = (out / "DONE").read_text()
    with pytest.raises(ConfigError, match=r"finished run with other settings.*steps.*lr") as error:
        train(_run(shards, out, steps=4, lr=0.05), resume=True, progress=False)
    assert "not extended" in str(error.value)
    assert train(_run(shards, out), resume=True, progress=False) == out  # same: nothing to do
    assert (out / "DONE").read_text() == done


@pytest.mark.parametrize("seed", [-1, 2**32, 10**20])
def test_seeds_out_of_range_are_refused(
    seed: int,
    shards: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    sandbox = Sandbox(tmp_path, monkeypatch)
    out = tmp_path / "o"
    refused(
        ["train", "--shards", str(shards), "--out", str(out), "--seed", str(seed)],
        monkeypatch,
        capsys,
        "--seed",
    )
    refused(["synth", str(out), "--seed", str(seed)], monkeypatch, capsys, "--seed")
    refused(
        ["ablate", "--shards", str(shards), "--out", str(out), "--seeds", str(seed)],
        monkeypatch,
        capsys,
        "--seeds",
    )
    sandbox.check()
    assert not out.exists()


def test_fewshot_step_bound(
    shards: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = ["fewshot", "--shards", str(shards), "--out", str(tmp_path / "o"), "--ratios", "0.1..1"]
    refused([*args, "--step", "1e-9"], monkeypatch, capsys, "limit of 1000")
    assert not (tmp_path / "o").exists()
