#!/usr/bin/env bash
# Create .venv (once) and install hierfedcea with its dev extra, naming each step as it runs.
# torch is installed first as the CPU build 2.13.0 (from the PyTorch CPU index, or whatever
# wheel pip's own configuration provides; TORCH_INDEX="" skips that index): a bare `torch`
# requirement would pull a multi-GB CUDA build. The package's torch range admits 2.13.0, so
# the last step installs no other torch. Re-running is a no-op until pyproject.toml changes.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
TORCH_INDEX=${TORCH_INDEX-https://download.pytorch.org/whl/cpu}
stamp=.venv/.hierfedcea-installed
if [ -f "$stamp" ] && [ ! pyproject.toml -nt "$stamp" ]; then
  exit 0
fi
start=$SECONDS
step() { printf '\n[setup %s, %ss] %s\n' "$1" $((SECONDS - start)) "$2"; }
if [ ! -x .venv/bin/python ]; then
  if ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
    echo "hierfedcea needs Python >= 3.11 (Flower 1.42's floor); $PY is $("$PY" --version 2>&1)." >&2
    echo "Run with PYTHON=python3.11 (or newer) $0" >&2
    exit 1
  fi
  step 1/4 "creating .venv with $("$PY" --version 2>&1)"
  "$PY" -m venv .venv
fi
step 2/4 "upgrading pip"
.venv/bin/python -m pip install --upgrade pip
step 3/4 "installing torch 2.13.0, the CPU build (about 200 MB)"
.venv/bin/python -m pip install --no-deps --retries 1 "torch==2.13.0" \
  ${TORCH_INDEX:+--extra-index-url "$TORCH_INDEX"}
step 4/4 "installing hierfedcea[dev] and its dependencies (Flower with Ray, Opacus, numba, ...)"
.venv/bin/python -m pip install -e ".[dev]"
touch "$stamp"
printf '\n[setup done in %ss] .venv is ready: %s\n' $((SECONDS - start)) "$(.venv/bin/python --version)"
