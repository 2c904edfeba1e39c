#!/usr/bin/env bash
# The test command: set up, lint, type-check, run the test suite and the metric regression check.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. "${TRAJBENCH_VENV:-.venv}/bin/activate"
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
ruff check .
mypy
python -m pytest -q -p no:cacheprovider
trajbench regress --baseline leaderboards/regression.json
