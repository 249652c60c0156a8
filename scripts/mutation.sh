#!/usr/bin/env bash
# Mutation testing: run the targeted mutants of scripts/mutants.toml against their tests and
# print the survivors (exit 1 if any). Slow (minutes per package), so not part of CI.
# Usage: scripts/mutation.sh [--only ID ...] [--jobs N] [--list]
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
exec .venv/bin/python scripts/mutation.py "$@"
