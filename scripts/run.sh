#!/usr/bin/env bash
# The README's main command: set up .venv if missing, then the main job on a small CPU default:
# XSRL on the pendulum with the quick preset (4 agents, 3 short epochs).
# Extra key=value arguments go to the trainer, e.g. `bash scripts/run.sh env=cheetah`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export JAX_PLATFORMS=${JAX_PLATFORMS:-cpu}
exec .venv/bin/python -m xsrl_jax.train preset=quick "$@"
