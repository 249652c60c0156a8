#!/usr/bin/env bash
# Create .venv (once) and install hierfedcea with its dev extra.
# torch is installed first as the CPU build 2.13.0 (a bare `torch` requirement would pull a
# multi-GB CUDA build); the package's torch range admits it, so pip installs nothing more.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.hierfedcea-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  .venv/bin/python -m pip install --quiet --upgrade pip
  .venv/bin/python -m pip install --quiet "torch==2.13.0"
  .venv/bin/python -m pip install --quiet -e ".[dev]"
  touch "$stamp"
fi
