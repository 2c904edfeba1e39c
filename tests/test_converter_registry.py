"""The source registry: every registered source resolves to its Converter, the CLI reads
the registry (a source added by one registration converts), and tables take its labels."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from trajbench.cli import _app
from trajbench.converters.common import ConvertConfig, Converter, load_converter
from trajbench.core import sources
from trajbench.core.errors import ConfigError


def test_every_registered_source_resolves_to_its_converter() -> None:
    assert set(sources.SOURCE_NAMES) >= {"nuscenes", "scenarionet"}
    for name in sources.SOURCE_NAMES:
        converter = load_converter(name)
        assert isinstance(converter, Converter) and converter.name == name


def test_unknown_source_lists_the_registered_ones() -> None:
    with pytest.raises(ConfigError, match=r"unknown source 'waymo'.*nuscenes.*scenarionet"):
        load_converter("waymo")


def test_labels_follow_the_mini_flag() -> None:
    spec = sources.source_spec("scenarionet")
    assert spec.label(mini=True) == "real nuScenes-mini via ScenarioNet"
    assert spec.label(mini=False) == "real nuScenes via ScenarioNet"
    plain = sources.SourceSpec("x", "m:A", "one line", table_label="X data")
    assert plain.label(mini=True) == plain.label(mini=False) == "X data"


class _RecordingConverter:
    name = "recording"
    option_names = ("split_seed",)
    calls: list[dict[str, Any]] = []

    def convert(
        self,
        source: Path,
        out: Path,
        *,
        version: str,
        splits: Sequence[str],
        config: ConvertConfig,
        progress: bool,
        log: Callable[[str], None],
        options: Mapping[str, Any],
    ) -> dict[str, Any]:
        self.calls.append({"source": source, "splits": list(splits), "options": dict(options)})
        return {"splits": {"train": 3}, "data_source": "recorded"}


RECORDING = _RecordingConverter()


def test_a_source_added_by_one_registration_converts(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    spec = sources.SourceSpec(
        "recording", "test_converter_registry:RECORDING", "a test source", "recorded data"
    )
    monkeypatch.setitem(sources.SOURCES, "recording", spec)
    RECORDING.calls.clear()
    result = CliRunner().invoke(
        _app,
        ["convert", str(tmp_path), "--source", "recording", "--out", str(tmp_path / "o"),
         "--split-seed", "4", "--no-progress"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert '"recorded"' in result.output
    # only the options the converter declares reach it
    assert RECORDING.calls == [
        {"source": tmp_path, "splits": ["all"], "options": {"split_seed": 4}}
    ]


def test_a_registration_naming_another_object_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    spec = sources.SourceSpec("wrong", "test_converter_registry:RECORDING", "x", "x")
    monkeypatch.setitem(sources.SOURCES, "wrong", spec)
    with pytest.raises(ConfigError, match="is not a Converter named 'wrong'"):
        load_converter("wrong")
