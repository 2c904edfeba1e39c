"""What a non-editable install ships.

- The repository's ``converters/``, ``baselines/`` and ``leaderboards/`` are installed
  under ``trajbench.`` (``trajbench/converters`` and the others are links to them), so
  site-packages gets no generic top-level package of those names.
- The files the commands read from ``leaderboards/`` are package data
  (``[tool.setuptools.package-data]``), found through ``trajbench.leaderboards``, not
  relative to a source checkout."""

from __future__ import annotations

import ast
import fnmatch
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from trajbench import leaderboards
from trajbench.harness import regress
from trajbench.report import published

ROOT = Path(__file__).resolve().parents[1]


def _package_data_patterns() -> list[str]:
    if sys.version_info < (3, 11):  # pragma: no cover - tomllib is 3.11+
        pytest.skip("tomllib needs Python 3.11+")
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    setuptools = config["tool"]["setuptools"]
    assert setuptools["packages"]["find"]["include"] == ["trajbench*", "trajllm*"]
    return list(setuptools["package-data"]["trajbench.leaderboards"])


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


LINKED = ("converters", "baselines", "leaderboards")


def test_the_linked_folders_are_the_repository_folders() -> None:
    for name in LINKED:
        link = ROOT / "trajbench" / name
        assert link.is_symlink(), link
        assert link.resolve() == (ROOT / name).resolve()


def test_no_module_imports_a_linked_folder_by_its_top_level_name() -> None:
    """One module object per file: ``trajbench.converters.x`` and ``trajbench.converters.x`` would be
    two copies of the same code, with two registries and two sets of classes."""
    offenders = []
    for folder in ("trajbench", "trajllm", "tests", "benchmarks", *LINKED):
        for path in sorted((ROOT / folder).rglob("*.py")):
            tree = ast.parse(path.read_text(), filename=str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                offenders += [
                    f"{path.relative_to(ROOT)}:{node.lineno} {name}"
                    for name in names
                    if name.split(".")[0] in LINKED
                ]
    assert offenders == []


def _not_sources(folder: str, names: list[str]) -> set[str]:
    """What a copy of the checkout leaves out: environments, outputs and caches."""
    at_top = Path(folder) == ROOT
    top_only = {".git", "build", "dist", "results", "data", "runs"}
    return {
        name
        for name in names
        if (at_top and (name in top_only or name.startswith(".venv")))
        or name == "__pycache__"
        or name.endswith((".egg-info", "_cache"))
    }


def test_a_wheel_installs_no_generic_top_level_package(tmp_path: Path) -> None:
    # built from a copy: an in-tree build reuses the checkout's build/ folder, stale files
    # included
    source = tmp_path / "source"
    shutil.copytree(
        ROOT,
        source,
        symlinks=True,
        ignore=_not_sources,
    )
    out = tmp_path / "wheel"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            str(source),
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(out),
        ],
        check=True,
        cwd=tmp_path,
    )
    (wheel,) = out.glob("trajbench-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top_level = {
        name.split("/")[0] for name in names if not name.split("/")[0].endswith(".dist-info")
    }
    assert top_level == {"trajbench", "trajllm"}
    for module in (
        "trajbench/converters/nuscenes/__init__.py",
        "trajbench/baselines/__init__.py",
        "trajbench/leaderboards/regression.json",
    ):
        assert module in names
    assert not any(name.startswith("trajbench/leaderboards/results/") for name in names)
