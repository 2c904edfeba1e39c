#!/usr/bin/env bash
# One command from a fresh clone: set up, then run the main job on the embedded default
# (synthesize a small nuScenes-format dataroot, convert, ablate, few-shot, tables+curves).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. "${TRAJBENCH_VENV:-.venv}/bin/activate"
trajbench demo --out "${1:-results/demo}"
