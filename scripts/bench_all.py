"""Every benchmark in one command, one table, one JSON (CPU or GPU).

    python scripts/bench_all.py --out runs/bench_cpu                                    # CPU: B = 32
    python scripts/bench_all.py --batch 32 1024 4096 --ceilings --out runs/bench_gpu  # GPU

Runs, each in its own process (a fresh JAX, so one benchmark's compilations and memory do not affect the next):
``bench_envs.py`` (env step, physics alone, renderer at 64 and 96), ``bench_train.py`` (XSRL training step next to
the env alone and the networks alone), ``bench_networks.py`` (the (phi, omega) Adam step per formulation, CPU only
by default: it is the CPU's question) and ``floors.py`` (work per agent; with ``--ceilings`` the card's measured
matmul and copy ceilings). Prints one table of every rate; ``--out DIR`` keeps each script's JSON there and writes
all of them with the table to ``DIR/all.json`` (``--json FILE``: only that one file).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

from benchutil import write_json

HERE = os.path.dirname(os.path.abspath(__file__))


def _run(script: str, args: list[str], out: str, timeout: int) -> dict:
    cmd = [sys.executable, os.path.join(HERE, script), *args, "--json", out]
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                       env=dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [HERE, os.path.dirname(HERE),
                                                                                   os.environ.get("PYTHONPATH")]))))
    res = {"command": " ".join(["python", f"scripts/{script}", *args]), "wall_s": time.perf_counter() - t,
           "returncode": p.returncode}
    if p.returncode == 0 and os.path.exists(out):
        with open(out) as f:
            res["result"] = json.load(f)
    else:
        res["error"] = (p.stdout[-1500:] + p.stderr[-3000:])
    return res


def table(results: dict) -> list[tuple]:
    rows = []
    envs = results.get("bench_envs", {}).get("result", {})
    for r in envs.get("rows", []):
        for k, v in r.items():
            if isinstance(v, float) and k not in ("batch",):
                rows.append(("env", r.get("env"), r.get("batch"), f"{k} /s", v))
    tr = results.get("bench_train", {}).get("result", {})
    for r in tr.get("rows", []):
        for k in ("train_ms", "env_ms", "nets_ms", "train_agent_steps_per_s"):
            rows.append(("train", r["env"], r["batch"], k, r[k]))
        rows.append(("train", r["env"], r["batch"], "train / env", r["train_ms"] / r["env_ms"]))
    nw = results.get("bench_networks", {}).get("result", {})
    for impl, v in (nw.get("steps") or {}).items():
        rows.append(("networks", "-", nw.get("batch"), f"Adam step ms ({impl})", v["ms_per_step"]))
    fl = results.get("floors", {}).get("result", {})
    for k, v in (fl.get("ceilings") or {}).items():
        rows.append(("ceiling", "-", "-", k, v))
    for name, r in (fl.get("envs") or {}).items():
        for part, c in r["per_agent"].items():
            rows.append(("floor", name, r["batch"], f"{part} MFLOP/agent", c["flops"] / 1e6))
            rows.append(("floor", name, r["batch"], f"{part} MB/agent", c["bytes"] / 1e6))
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="*", default=None, help="default: every env")
    p.add_argument("--batch", nargs="*", type=int, default=[32])
    p.add_argument("--steps", type=int, default=64)
    p.add_argument("--ceilings", action="store_true", help="measure the card's matmul and copy ceilings")
    p.add_argument("--skip", nargs="*", default=[], choices=["bench_envs", "bench_train", "bench_networks",
                                                             "floors"])
    p.add_argument("--timeout", type=int, default=1800, help="seconds per benchmark")
    p.add_argument("--out", default=None, help="folder for every benchmark's JSON and all.json")
    p.add_argument("--json", default=None, help="one JSON of every result and the table")
    args = p.parse_args()
    envs = ["--envs", *args.envs] if args.envs else []
    batch = ["--batch", *map(str, args.batch)]
    plan = {"bench_envs": ("bench_envs.py", envs + batch + ["--steps", "10"]),
            "bench_train": ("bench_train.py", envs + batch + ["--steps", str(args.steps)]),
            "bench_networks": ("bench_networks.py", ["--batch", str(args.batch[0]), "--impls", "fast", "auto"]),
            "floors": ("floors.py", envs + ["--batch", str(args.batch[0])] + (["--ceilings"] if args.ceilings
                                                                               else []))}
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.out or tmp
        os.makedirs(folder, exist_ok=True)
        for name, (script, a) in plan.items():
            if name in args.skip:
                continue
            print(f"# {name}: python scripts/{script} {' '.join(a)}", flush=True)
            results[name] = _run(script, a, os.path.join(folder, f"{name}.json"), args.timeout)
            if "error" in results[name]:
                print(f"  failed (rc {results[name]['returncode']}):\n{results[name]['error']}", flush=True)
    rows = table(results)
    print(f"{'bench':9s} {'env':9s} {'B':>5s}  {'metric':34s} {'value':>14s}")
    for bench, env, b, metric, v in rows:
        print(f"{bench:9s} {str(env):9s} {str(b):>5s}  {metric:34s} {v:14,.3f}")
    for path in filter(None, [args.json, args.out and os.path.join(args.out, "all.json")]):
        write_json(path, {"results": results, "table": rows})


if __name__ == "__main__":
    main()
