#!/usr/bin/env bash
# Create ./.venv (or $TRAJBENCH_VENV) and install trajbench with its dev, devkit and av2 extras.
# torch is pinned first to the CPU wheel: an unpinned torch would pull a multi-GB CUDA build.
#
# The packages that change what a run computes are held at exact versions by
# constraints.txt (pip -c), so that two fresh installs train the same numbers.
#
# The install is redone whenever pyproject.toml, constraints.txt or the torch pin changes:
# after a successful install the script stores their sha256 and the pin in
# $VENV/.trajbench-installed and skips only while all match (and the main imports work),
# so a stale venv cannot hide a dependency that was added or changed.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${TRAJBENCH_VENV:-.venv}"
TORCH="${TRAJBENCH_TORCH:-2.13.0}"
STAMP="$VENV/.trajbench-installed"
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
fi
. "$VENV/bin/activate"
want="pyproject.toml sha256 $(sha256sum pyproject.toml | cut -d' ' -f1); constraints.txt sha256 $(sha256sum constraints.txt | cut -d' ' -f1); torch==$TORCH"
have="$(cat "$STAMP" 2>/dev/null || true)"
if [ "$want" != "$have" ] || ! python -c "import trajbench, nuscenes, av2, pytest" >/dev/null 2>&1; then
  if [ -n "$have" ] && [ "$want" != "$have" ]; then
    echo "setup: pyproject.toml, constraints.txt or the torch pin changed since the last install; reinstalling"
  fi
  rm -f "$STAMP"
  python -m pip install -q --upgrade pip
  python -m pip install -q "torch==$TORCH"
  python -m pip install -q -c constraints.txt -e ".[dev,devkit,av2]"
  printf '%s\n' "$want" >"$STAMP.tmp" && mv "$STAMP.tmp" "$STAMP"
fi
