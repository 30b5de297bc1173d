"""scripts/benchutil.py's profile of one call: a real XLA:CPU trace of small scans, and a hand-made GPU-like trace
whose busy fraction is known exactly."""

from __future__ import annotations

import gzip
import importlib.util
import json
import os

import jax
import jax.numpy as jnp
import pytest

_spec = importlib.util.spec_from_file_location(
    "benchutil", os.path.join(os.path.dirname(__file__), "..", "scripts", "benchutil.py"))
benchutil = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(benchutil)

STEPS = 8


def _scan(n_layers: int):
    """A jitted scan of STEPS steps, each ``n_layers`` matmuls + tanh."""
    @jax.jit
    def f(x, ws):
        def body(c, _):
            for w in ws[:n_layers]:
                c = jnp.tanh(c @ w)
            return c, None
        return jax.lax.scan(body, x, None, length=STEPS)[0]
    return f


def _profile(n_layers: int, trace_dir) -> dict:
    x = jnp.ones((32, 32))
    ws = tuple(jnp.full((32, 32), 0.01 * (i + 1)) for i in range(4))
    f = _scan(n_layers)
    jax.block_until_ready(f(x, ws))  # compiled outside the trace
    return benchutil.trace_call(f, x, ws, steps=STEPS, trace_dir=str(trace_dir))


def test_cpu_trace_counts_the_ops_of_the_scan_body(tmp_path):
    one, four = _profile(1, tmp_path / "one"), _profile(4, tmp_path / "four")
    for p in (one, four):
        assert p["backend"] == "cpu" and p["memcpy_per_step"] is None
        assert p["trace"].endswith("perfetto_trace.json.gz") and p["call_s"] > 0
        assert p["kernels_per_step"] >= 1  # the body runs at least one op a step
        assert float(p["kernels_per_step"] * STEPS).is_integer()
        assert 0 < p["busy_fraction"] <= 1 and 0 < p["busy_fraction_of_call"] <= 1
        assert 0 < p["busy_s"] <= p["span_s"]
        shares = [t["share"] for t in p["top"]]
        assert 0 < len(shares) <= 10 and shares == sorted(shares, reverse=True)
        assert 0 < sum(shares) <= 1 + 1e-9
        assert all(isinstance(t["count"], int) and t["count"] >= 1 for t in p["top"])
        # the loop's own thunk spans its body: not an op
        assert not any(benchutil.CONTROL_FLOW.match(t["name"]) for t in p["top"])
    # each more matmul + tanh a step is at least one more op a step
    assert four["kernels_per_step"] >= one["kernels_per_step"] + 3
    # an op of the body runs once a step
    assert any(t["count"] == STEPS for t in one["top"])


def _gpu_trace(path, streams: bool):
    """A GPU-like trace: kernels on two streams (overlapping), a copy, XProf's derived 'XLA Ops' line repeating the
    kernels and a host op with hlo_op args; times in microseconds. ``streams``: the streams' threads are named
    "Stream #N(...)", as CUPTI's are, else they have other names."""
    stream = "Stream #{}({})" if streams else "queue {}: {}"
    def meta(kind, pid, tid, name):
        e = {"ph": "M", "pid": pid, "name": kind, "args": {"name": name}}
        return e if tid is None else {**e, "tid": tid}

    def x(pid, tid, name, ts, dur, **args):
        return {"ph": "X", "pid": pid, "tid": tid, "name": name, "ts": ts, "dur": dur, "args": args}
    events = [meta("process_name", 1, None, "/host:CPU"), meta("process_name", 7, None, "/device:GPU:0"),
              meta("thread_name", 7, 11, stream.format(11, "Compute")),
              meta("thread_name", 7, 12, stream.format(12, "Compute")),
              meta("thread_name", 7, 13, stream.format(13, "MemcpyH2D,MemcpyD2H")),
              meta("thread_name", 7, 99, "XLA Ops"),
              x(1, 1, "fusion.1", 0.0, 200.0, hlo_op="fusion.1"),
              x(7, 11, "loop_fusion", 100.0, 10.0, hlo_op="fusion.1"),
              x(7, 12, "gemm_kernel", 105.0, 20.0, hlo_op="dot.2"),  # overlaps the first: union 100..125
              x(7, 11, "loop_fusion", 140.0, 10.0, hlo_op="fusion.1"),  # 140..150
              x(7, 13, "MemcpyD2H", 150.0, 30.0, memcpy_details="kind_src:device"),  # not a kernel
              x(7, 99, "fusion.1", 100.0, 50.0)]
    with gzip.open(path, "wt") as f:
        json.dump({"displayTimeUnit": "ns", "traceEvents": events}, f)


@pytest.mark.parametrize("streams", [True, False])
def test_gpu_trace_busy_fraction_is_the_union_of_kernel_intervals(tmp_path, streams):
    path = str(tmp_path / "perfetto_trace.json.gz")
    _gpu_trace(path, streams)
    p = benchutil.profile_summary(path, steps=2, call_s=100e-6)
    assert p["backend"] == "gpu"
    assert p["kernels_per_step"] == 1.5 and p["memcpy_per_step"] == 0.5
    assert p["busy_s"] == pytest.approx(35e-6) and p["span_s"] == pytest.approx(50e-6)
    assert p["busy_fraction"] == pytest.approx(35 / 50)
    assert p["busy_fraction_of_call"] == pytest.approx(35 / 100)
    assert p["top"] == [{"name": "gemm_kernel", "share": pytest.approx(0.5), "count": 1},
                        {"name": "loop_fusion", "share": pytest.approx(0.5), "count": 2}]
    assert benchutil.profile_summary(path, steps=2)["busy_fraction_of_call"] is None


def test_a_trace_without_device_ops_is_refused(tmp_path):
    path = str(tmp_path / "empty.json")
    with open(path, "w") as f:
        json.dump({"traceEvents": [{"ph": "X", "pid": 1, "tid": 1, "name": "python", "ts": 0.0, "dur": 1.0}]}, f)
    with pytest.raises(ValueError, match="no CPU device op events in trace"):
        benchutil.profile_summary(path, steps=1)
    with pytest.raises(ValueError, match="steps must be >= 1, got 0"):
        benchutil.profile_summary(path, steps=0)
