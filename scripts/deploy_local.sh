#!/usr/bin/env bash
# Run the app on a real Flower deployment on loopback: a SuperLink with TLS (a throwaway CA)
# and SuperNode authentication, and N SuperNodes, each given its facility by --node-config.
# Everything is stopped when the run ends. Usage:
#   scripts/deploy_local.sh --nodes 3 -c "num-server-rounds=2 fleet.data-days=1.0"
# See docs/deployment.md.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
exec .venv/bin/python -m hierfedcea.deploy "$@"
