"""The README holds what it promises: at most 250 lines, and its Python API example runs
as written on a shard folder."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from shard_fixtures import write_shard_folder

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_readme_is_short() -> None:
    assert len(README.read_text().splitlines()) <= 250


def test_the_python_api_example_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) == 1
    shards = write_shard_folder(tmp_path / "shards", {"train": 12, "val": 6})
    code = blocks[0].replace('"shards/"', repr(str(shards)))
    namespace: dict[str, object] = {}
    exec(compile(code, str(README), "exec"), namespace)
    result = namespace["result"]
    printed = capsys.readouterr().out
    assert len(result.per_sample) == 6  # type: ignore[attr-defined]
    assert printed.startswith(repr(result.metrics["minADE_5"]))  # type: ignore[attr-defined]
