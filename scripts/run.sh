#!/usr/bin/env bash
# The README's main command: set up .venv if missing, then run the main job on a small CPU default.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export JAX_PLATFORMS=${JAX_PLATFORMS:-cpu}
exec .venv/bin/python -m envs_mjx.demo "$@"
