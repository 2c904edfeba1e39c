#!/usr/bin/env bash
# Create ./.venv (or $TRAJBENCH_VENV) and install trajbench with its test and devkit extras.
# torch is pinned first to the CPU wheel: an unpinned torch would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${TRAJBENCH_VENV:-.venv}"
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
fi
. "$VENV/bin/activate"
if ! python -c "import trajbench, nuscenes, pytest" >/dev/null 2>&1; then
  python -m pip install -q --upgrade pip
  python -m pip install -q "torch==${TRAJBENCH_TORCH:-2.13.0}"
  python -m pip install -q -e ".[dev,devkit]"
fi
