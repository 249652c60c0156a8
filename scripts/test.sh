#!/usr/bin/env bash
# Set up (once) and run the checks: lint, types, the test suite (unit + integration).
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
export PYTHONHASHSEED=0
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy
# two workers (the machine's two cores); the real-Flower integration tests share one of them,
# one after another (their group "flwr"), while the other takes the unit tests
.venv/bin/python -m pytest -q -n 2 --dist loadgroup "$@"
