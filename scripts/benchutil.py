"""Helpers shared by the benchmark scripts (``python scripts/bench_*.py`` puts this folder on sys.path): timing,
profiling one call (:func:`trace_call`, :func:`profile_summary`) and writing the JSON report."""

from __future__ import annotations

import collections
import glob
import gzip
import json
import os
import re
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


# GPU: threads of a device process that XProf derives from the kernels (they repeat them); used when the device
# process has no "Stream #..." threads to pick instead
DERIVED_THREADS = ("XLA Modules", "XLA Ops", "Async XLA Ops", "Steps", "Framework Name Scope", "Framework Ops",
                   "TensorFlow Name Scope", "TensorFlow Ops", "Source code", "XLA TraceMe", "Launch Stats")
MEMCPY = re.compile(r"memcpy|memset", re.IGNORECASE)
# XLA:CPU: the thunks of control flow (while loops, conditionals, calls) run the ops of their bodies, nested
CONTROL_FLOW = re.compile(r"(while|cond|conditional|call)(\.|$)")


def _union(intervals) -> float:
    """Length of the union of (start, end) intervals."""
    total, end = 0.0, -float("inf")
    for a, b in sorted(intervals):
        if b > end:
            total += b - max(a, end)
            end = b
    return total


def _containers(events) -> set:
    """Indices (into ``events``) of the events that contain another one of the same thread."""
    by_thread = collections.defaultdict(list)
    for i, e in enumerate(events):
        by_thread[(e["pid"], e.get("tid"))].append(i)
    out = set()
    for idx in by_thread.values():
        idx.sort(key=lambda i: (events[i]["ts"], -events[i].get("dur", 0)))
        open_ = []  # the enclosing events of the current one, innermost last
        for i in idx:
            ts = events[i]["ts"]
            while open_ and events[open_[-1]]["ts"] + events[open_[-1]].get("dur", 0) <= ts:
                open_.pop()
            if open_:
                out.add(open_[-1])
            open_.append(i)
    return out


def profile_summary(trace_path: str, steps: int, call_s: float | None = None, top: int = 10) -> dict:
    """The device ops of one traced call, from JAX's ``perfetto_trace.json.gz`` (or a plain ``.json``) at
    ``trace_path``: ops per training step (of ``steps``), how busy the device was, the ``top`` ops by total time.

    Which events are the device's ops:

    - GPU (a process whose ``process_name`` metadata contains ``/device:GPU``): the complete ('X') events of those
      processes, on their ``Stream #...`` threads (CUPTI's kernels and copies; without such threads, every thread
      but XProf's derived ones, ``DERIVED_THREADS``). Memory copies and sets (the event's name matches
      memcpy/memset, or its args have ``memcpy_details``/``memset_details``) are counted apart (``memcpy_per_step``)
      and left out of everything else.
    - CPU (no GPU process): XLA:CPU's thunk executor gives each op it runs an 'X' event named after the HLO op
      (``ynn_fusion``, ``wrapped_tanh``, ``copy.3``, ``while.2``) with args ``hlo_op`` and ``hlo_module``, on the
      client's thread (``tf_XLAPjRtCpuClient/...``) or the intra-op pool's (``tf_XLAEigen/...``); its completion
      markers (``end: NAME``) carry no ``hlo_op`` and are not counted. Control-flow thunks (while, conditional,
      call) are left out: their events span the ops of their bodies, or, when the body goes on asynchronously on
      other threads, only part of it; one is an op whose name is that of control flow (``CONTROL_FLOW``) or whose
      interval holds another op of its thread. ``memcpy_per_step`` is None (copies are ops there).

    Returns {backend, kernels_per_step, memcpy_per_step, busy_fraction (union of the op intervals over the span
    from the first op's start to the last op's end), busy_fraction_of_call (that union over ``call_s``, the call's
    host-measured seconds; None without it), busy_s, span_s, top: [{name, share (of the ops' summed time), count}]
    sorted by share}. Raises ValueError when the trace has no such op."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps!r}")
    opener = gzip.open if trace_path.endswith(".gz") else open
    with opener(trace_path, "rt") as f:
        trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    process = {e["pid"]: e.get("args", {}).get("name", "") for e in events
               if e.get("ph") == "M" and e.get("name") == "process_name"}
    thread = {(e["pid"], e.get("tid")): e.get("args", {}).get("name", "") for e in events
              if e.get("ph") == "M" and e.get("name") == "thread_name"}
    complete = [e for e in events if e.get("ph") == "X" and "ts" in e]
    gpus = {pid for pid, name in process.items() if "/device:GPU" in name}
    memcpy = None
    if gpus:
        backend = "gpu"
        on_gpu = [e for e in complete if e["pid"] in gpus]
        streams = {k for k, name in thread.items() if k[0] in gpus and name.startswith("Stream")}
        if streams:
            on_gpu = [e for e in on_gpu if (e["pid"], e.get("tid")) in streams]
        else:
            on_gpu = [e for e in on_gpu if thread.get((e["pid"], e.get("tid")), "") not in DERIVED_THREADS]

        def is_copy(e):
            args = e.get("args", {})
            return bool(MEMCPY.search(e.get("name", ""))) or "memcpy_details" in args or "memset_details" in args
        ops = [e for e in on_gpu if not is_copy(e)]
        memcpy = sum(map(is_copy, on_gpu)) / steps
    else:
        backend = "cpu"
        xla = [e for e in complete if "hlo_op" in e.get("args", {})]
        nested = _containers(xla)
        ops = [e for i, e in enumerate(xla) if i not in nested and not CONTROL_FLOW.match(e.get("name", ""))]
    if not ops:
        raise ValueError(f"no {backend.upper()} device op events in trace {trace_path!r} "
                         f"(processes: {sorted(process.values())})")
    intervals = [(e["ts"], e["ts"] + e.get("dur", 0.0)) for e in ops]
    busy = _union(intervals) * 1e-6  # trace times are microseconds
    span = (max(b for _, b in intervals) - min(a for a, _ in intervals)) * 1e-6
    total = collections.Counter()
    count = collections.Counter()
    for e in ops:
        total[e["name"]] += e.get("dur", 0.0)
        count[e["name"]] += 1
    summed = sum(total.values())
    ranked = sorted(total, key=lambda n: (-total[n], n))[:top]
    return {"backend": backend, "kernels_per_step": len(ops) / steps, "memcpy_per_step": memcpy,
            "busy_fraction": busy / span if span > 0 else 1.0,
            "busy_fraction_of_call": busy / call_s if call_s else None, "busy_s": busy, "span_s": span,
            "top": [{"name": n, "share": total[n] / summed if summed > 0 else 0.0, "count": count[n]}
                    for n in ranked]}


def trace_call(fn, *args, steps: int, trace_dir: str) -> dict:
    """One call of ``fn(*args)`` (already compiled and warm) under ``jax.profiler.trace(trace_dir)``, timed on the
    host: :func:`profile_summary` of its Perfetto trace (the newest under ``trace_dir``) with ``call_s`` (the traced
    call's seconds) and ``trace`` (the file) added."""
    os.makedirs(trace_dir, exist_ok=True)
    with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        call_s = time.perf_counter() - t
    paths = glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"), recursive=True)
    if not paths:
        raise FileNotFoundError(f"no perfetto_trace.json.gz under {trace_dir!r} after jax.profiler.trace")
    path = max(paths, key=os.path.getmtime)
    return {**profile_summary(path, steps, call_s), "call_s": call_s, "trace": path}
