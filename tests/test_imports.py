"""`trajbench --help` and the light commands must not import torch (fixed start-up cost)."""

from __future__ import annotations

import subprocess
import sys


def _imported_modules(*args: str) -> set[str]:
    """Module names ``python -X importtime -m trajbench ARGS`` imports (from its stderr)."""
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "trajbench", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    names = set()
    for line in done.stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            names.add(line.rsplit("|", 1)[1].strip())
    return names


def test_help_does_not_import_torch() -> None:
    modules = _imported_modules("--help")
    assert "trajbench.cli" in modules  # the parse saw the imports at all
    assert not {m for m in modules if m == "torch" or m.startswith("torch.")}


def test_convert_help_does_not_import_torch() -> None:
    modules = _imported_modules("convert", "--help")
    assert "trajbench.converters.common" in modules  # the convert command module was loaded
    assert "torch" not in modules
