"""What a non-editable install ships: the files the commands read from ``leaderboards/``
are package data (``[tool.setuptools.package-data]``) and are found through the
``leaderboards`` package, not relative to a source checkout."""

from __future__ import annotations

import fnmatch
import sys
from pathlib import Path

import pytest

import leaderboards
from trajbench.harness import regress
from trajbench.report import published

ROOT = Path(__file__).resolve().parents[1]


def _package_data_patterns() -> list[str]:
    if sys.version_info < (3, 11):  # pragma: no cover - tomllib is 3.11+
        pytest.skip("tomllib needs Python 3.11+")
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    setuptools = config["tool"]["setuptools"]
    assert "leaderboards" in setuptools["packages"]["find"]["include"]
    return list(setuptools["package-data"]["leaderboards"])


def test_published_tables_and_baseline_are_found_through_the_package() -> None:
    assert leaderboards.data_dir() == Path(leaderboards.__file__).parent
    assert published.PUBLISHED == leaderboards.data_dir() / "published"
    assert regress.DEFAULT_BASELINE == leaderboards.data_dir() / "regression.json"
    assert published.load_published("table5_ablation_k5")["status"] == "published"


def test_every_file_the_commands_read_is_package_data() -> None:
    patterns = _package_data_patterns()
    read = sorted(published.PUBLISHED.glob("*.json")) + [regress.DEFAULT_BASELINE]
    assert len(read) >= 8  # seven published tables and the baseline
    for path in read:
        relative = path.relative_to(leaderboards.data_dir()).as_posix()
        assert any(fnmatch.fnmatch(relative, p) for p in patterns), relative
    # the measured results are what the commands write, not shipped
    assert not any(fnmatch.fnmatch("results/demo-synthetic/tables/a.json", p) for p in patterns)
