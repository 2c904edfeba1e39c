"""Errors that name the next step: the message says what to run or pass, not only what
is wrong."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from shard_fixtures import write_shard_folder

from trajbench.core.errors import ConfigError, DataError
from trajbench.harness.options import TrainingOptions, resolve_splits


def test_every_sample_in_one_split_says_convert_again_with_seeded_splits(tmp_path: Path) -> None:
    root = write_shard_folder(tmp_path / "shards", {"train": 8}, with_maps=False)
    with pytest.raises(ConfigError) as error:
        resolve_splits(root, TrainingOptions())
    message = str(error.value)
    assert "every sample is in the one split 'train'" in message
    assert "convert again with --split-mode seeded" in message and "--report-split" in message


def test_two_splits_without_the_usual_names_name_the_flag(tmp_path: Path) -> None:
    root = write_shard_folder(tmp_path / "shards", {"a": 4, "b": 4}, with_maps=False)
    with pytest.raises(ConfigError, match=r"pass --train-split with one of them"):
        resolve_splits(root, TrainingOptions())


def test_a_wrong_version_lists_the_versions_that_exist(tmp_path: Path) -> None:
    from trajbench.converters.nuscenes.tables import read_tables

    (tmp_path / "v1.0-mini").mkdir()
    (tmp_path / "v1.0-mini" / "scene.json").write_text("[]")
    (tmp_path / "v2-empty").mkdir()  # no scene.json: not a version folder
    with pytest.raises(DataError, match=r"v1.0-trainval: no such folder; it holds v1.0-mini: "):
        read_tables(tmp_path, "v1.0-trainval")
    with pytest.raises(DataError, match=r"no version folder .* with scene.json"):
        read_tables(tmp_path / "v2-empty", "v1.0-mini")


def test_an_unknown_model_names_the_plugin_form(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from trajbench import cli

    shards = write_shard_folder(tmp_path / "shards", {"mini_train": 8, "mini_val": 4})
    argv = ["trajbench", "train", "--shards", str(shards), "--out", str(tmp_path / "run")]
    monkeypatch.setattr(sys, "argv", [*argv, "--model", "mymodel", "--quiet"])
    with pytest.raises(SystemExit) as exit_info:
        cli.app()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "unknown model 'mymodel'" in err and "package.module:factory" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "run").exists()


def test_version_and_help_fit_80_columns(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from trajbench import cli
    from trajbench.cli.app import COMMAND_MODULES

    monkeypatch.setattr(sys, "argv", ["trajbench", "--version"])
    with pytest.raises(SystemExit):
        cli.app()
    assert capsys.readouterr().out.startswith("trajbench ")
    monkeypatch.setenv("COLUMNS", "80")
    for name in COMMAND_MODULES:
        monkeypatch.setattr(sys, "argv", ["trajbench", name, "--help"])
        with pytest.raises(SystemExit):
            cli.app()
        text = capsys.readouterr().out
        assert "Example:" in text and f"trajbench {name}" in text.split("Example:")[1], name
        assert "<bool>" not in text and "list[" not in text and "…" not in text, name
        options = [line for line in text.splitlines() if line.startswith("  -")]
        assert all(len(line) <= 80 for line in options), name
