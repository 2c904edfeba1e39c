#!/usr/bin/env bash
# The test command: set up, lint, check formatting and the import layers, type-check, run
# the test suite and the metric regression check.
#
#   bash scripts/test.sh                          everything (what CI runs)
#   bash scripts/test.sh tests/test_x.py -k y     setup and lint, then only `pytest <args>`
#                                                 (no regression measurement)
#
# The whole suite runs on one pytest-xdist worker per core (TRAJBENCH_TEST_WORKERS
# overrides the count; 0 runs it in one process), a test file per worker at a time so
# that a file's module fixtures are built once; each worker trains on one torch thread
# (tests/conftest.py).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. "${TRAJBENCH_VENV:-.venv}/bin/activate"
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
ruff check .
ruff format --check .
lint-imports --no-cache
mypy
if [ "$#" -eq 0 ]; then
  python -m pytest -q -p no:cacheprovider --durations=15 \
    -n "${TRAJBENCH_TEST_WORKERS:-auto}" --dist loadfile
else
  python -m pytest -q -p no:cacheprovider --durations=15 "$@"
fi
if [ "$#" -eq 0 ]; then
  # The one full regression measurement of a CI run (tests/test_regress.py runs only a
  # cheap 8-step planted regression and the comparison on planted inputs).
  trajbench regress --baseline leaderboards/regression.json
fi
