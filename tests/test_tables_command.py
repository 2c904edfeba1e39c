"""`trajbench tables`: every format regenerated from the table JSON alone equals what the
study wrote, byte for byte."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
from test_report import _interval_table, _table
from typer.testing import CliRunner

from trajbench import report
from trajbench.cli import _app
from trajbench.core.errors import DataError
from trajbench.report.render import from_json, to_json


def _table_with_study_extras() -> report.Table:
    """A study adds its provenance facts in the order it learns them, not sorted."""
    table = _table()
    table.provenance = replace(
        table.provenance,
        extra={"training budget": "800 steps", "caps": "16 agents", "folds": "fold 0: a | b"},
    )
    return table


@pytest.mark.parametrize("make", [_table, _interval_table, _table_with_study_extras])
def test_formats_regenerate_from_the_json(tmp_path: Path, make: object) -> None:
    table = make()  # type: ignore[operator]
    folder = tmp_path / "study" / "tables"
    written = report.write_table(table, folder)
    original = {k: p.read_bytes() for k, p in written.items()}
    for key in ("md", "csv", "tex", "provenance"):
        written[key].unlink()
    result = CliRunner().invoke(_app, ["tables", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert {k: p.read_bytes() for k, p in written.items()} == original
    assert to_json(from_json(to_json(table))) == to_json(table)


def test_a_json_without_column_details_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "tables" / "old.json"
    path.parent.mkdir()
    path.write_text('{"name": "old", "title": "t", "columns": [{"key": "m"}], "rows": []}')
    result = CliRunner().invoke(_app, ["tables", str(path)])
    assert isinstance(result.exception, DataError)
    assert str(path) in str(result.exception) and "not a table written by trajbench" in str(
        result.exception
    )
    assert sorted(p.name for p in path.parent.iterdir()) == ["old.json"]  # nothing written
