#!/usr/bin/env bash
# Makes .venv/ of this checkout if it is missing, from the lock file (exact versions), and installs the project.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c "import envs_mjx, jax, mujoco.mjx, brax, pytest, xdist, cv2, rliable, importlinter, grimp" 2>/dev/null; then
  echo "setting up .venv from requirements-lock.txt ..." >&2
  "$PY" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
  .venv/bin/python -m pip install -q -r requirements-lock.txt
  .venv/bin/python -m pip install -q --no-deps -e .
fi
