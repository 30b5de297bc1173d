"""Timing helper shared by the benchmark scripts (``python scripts/bench_*.py`` puts this folder on sys.path)."""

from __future__ import annotations

import statistics
import time

import jax


def timed(fn, *args, repeats: int, reduce=statistics.median) -> float:
    """Seconds of ``fn(*args)`` (median, or ``reduce``, of ``repeats`` calls) after one warm-up (compile) call."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return reduce(times)
