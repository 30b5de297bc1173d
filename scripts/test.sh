#!/usr/bin/env bash
# The README's test command: set up .venv if missing, then run the CPU test suite.
# Two pytest-xdist workers, a test file each (their module fixtures are built once), the costliest files first
# (tests/conftest.py); the suite is CPU-bound (tracing, compiling, running: BENCHMARKS.md, "Test suite").
# XSRL_TEST_WORKERS=0: one process.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export JAX_PLATFORMS=cpu
exec .venv/bin/python -m pytest -q -n "${XSRL_TEST_WORKERS:-2}" --dist loadfile --no-loadscope-reorder "$@"
