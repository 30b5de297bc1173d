"""Helpers shared by the benchmark scripts (``python scripts/bench_*.py`` puts this folder on sys.path): timing and
writing the JSON report."""

from __future__ import annotations

import json
import os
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


def first_call(label: str, fn, *args) -> tuple:
    """Lowers, compiles and runs the jitted ``fn`` once, timing each part and printing as it goes (so a run cut by a
    time limit still says which part it was in). Returns (compiled program, {lower_s, compile_s, first_run_s,
    first_call_s, stablehlo_lines}, the first run's output); the timed calls should use the compiled program."""
    print(f"  [{label}] lowering ...", flush=True)
    t0 = time.perf_counter()
    lowered = fn.lower(*args)
    t1 = time.perf_counter()
    lines = lowered.as_text().count("\n")
    print(f"  [{label}] lowered in {t1 - t0:.1f} s ({lines} StableHLO lines); compiling ...", flush=True)
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    print(f"  [{label}] compiled in {t3 - t2:.1f} s; first run ...", flush=True)
    out = jax.block_until_ready(compiled(*args))
    t4 = time.perf_counter()
    print(f"  [{label}] first run {t4 - t3:.2f} s", flush=True)
    return compiled, {"lower_s": t1 - t0, "compile_s": t3 - t2, "first_run_s": t4 - t3, "first_call_s": t4 - t0,
                      "stablehlo_lines": lines}, out


def write_json(path: str, obj) -> None:
    """Writes ``obj`` to ``path`` as indented JSON, making its folder first."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(obj, f, indent=1)
