"""One Python script in a fresh interpreter, from the repository root: what a command
imports is seen only in a process that has imported nothing else."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_script(script: str) -> subprocess.CompletedProcess[str]:
    """``python -c script`` in the repository root, its output captured as text; a
    non-zero exit raises ``CalledProcessError``."""
    return subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, check=True
    )
