#!/usr/bin/env bash
# Set up (once) and run the main job: the default 30-facility HierFedCEA simulation through
# Flower's simulation engine (`flwr run`), on a private loopback SuperLink that is stopped
# (by its pid) when the run ends. Outputs go to outputs/main/ (override: OUT=...).
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
OUT=${OUT:-$PWD/outputs/main}
exec .venv/bin/python -m hierfedcea.launch \
  flwr run . --stream --federation-config "num-supernodes=30 client-resources-num-cpus=1" \
  --run-config "output-dir=\"$OUT\"" "$@"
