"""Speed of the original PyBullet maze stepped B at a time (``envs_bullet.vector.VecMaze``), in-process or with workers.

    python scripts/bench_maze_bullet.py --batch 32 --steps 100 --workers 0 1 2 --json docs/bench/maze_bullet_cpu.json

(``--append`` adds this run to the runs already in the file: a loaded and an idle machine, say.)

For each ``--workers`` value: builds ``VecMaze(batch, workers=w)`` (srl mode, the pretraining setting; its start-up
time is reported apart), resets, then times ``--steps`` calls of ``step`` with uniform random actions in [-1, 1]
(bumps included, auto-reset included; every agent-step renders one 96x96 TinyRenderer frame and resizes it to 64x64,
which is what costs). The timed runs of the configurations are interleaved, so that other load on a shared machine
biases none of them. Reports agent-steps/s (median of ``--repeats`` runs), the load average before and after, and
``fastest``, the configuration that was fastest under the load the machine had (``DEFAULT_WORKERS`` follows it).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from envs_bullet import vector  # noqa: E402


def bench(batch: int, steps: int, workers: list[int], repeats: int, mode: str, seed: int = 0) -> list[dict]:
    """One row per ``workers`` value; the timed runs are interleaved (w0, w1, ..., w0, w1, ...) so that the other
    load of a shared machine biases no configuration."""
    venvs, startup = {}, {}
    rng = np.random.RandomState(seed)
    try:
        for w in workers:
            t0 = time.perf_counter()
            venvs[w] = vector.VecMaze(batch, seed=seed, workers=w, mode=mode)
            venvs[w].reset()
            startup[w] = time.perf_counter() - t0
            for _ in range(3):  # warm-up
                venvs[w].step(rng.uniform(-1, 1, (batch, 2)).astype(np.float32))
        rates = {w: [] for w in workers}
        for _ in range(repeats):
            actions = rng.uniform(-1, 1, (steps, batch, 2)).astype(np.float32)
            for w in workers:
                t = time.perf_counter()
                for a in actions:
                    venvs[w].step(a)
                rates[w].append(batch * steps / (time.perf_counter() - t))
    finally:
        for v in venvs.values():
            v.close()
    return [{"workers": w, "batch": batch, "steps": steps, "agent_steps_per_s": float(np.median(rates[w])),
             "runs": [float(r) for r in rates[w]], "startup_s": startup[w]} for w in workers]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=100, help="timed VecMaze.step calls per run")
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--mode", default="srl", choices=["srl", "task"])
    ap.add_argument("--json", default=None)
    ap.add_argument("--append", action="store_true",
                    help="add this run to the runs already in --json (an idle and a loaded machine, say)")
    args = ap.parse_args()
    load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    rows = bench(args.batch, args.steps, args.workers, args.repeats, args.mode)
    for row in rows:
        w = row["workers"]
        print(f"workers={w}: {row['agent_steps_per_s']:.0f} agent-steps/s (runs {[round(r) for r in row['runs']]}, "
              f"start-up {row['startup_s']:.2f} s)", flush=True)
    fastest = max(rows, key=lambda r: r["agent_steps_per_s"])["workers"]
    print(f"fastest: workers={fastest} (DEFAULT_WORKERS = {vector.DEFAULT_WORKERS})")
    import pybullet

    report = {
        "meta": {"command": "python " + " ".join([os.path.relpath(__file__)] + sys.argv[1:]),
                 "what": "VecMaze.step agent-steps/s (srl: one 96x96 TinyRenderer frame + cv2 cubic resize per "
                         "agent-step, random actions, auto-reset)",
                 "mode": args.mode, "python": platform.python_version(), "machine": platform.machine(),
                 "cpus": os.cpu_count(), "pybullet_api": pybullet.getAPIVersion(),
                 "load_avg_1min_before": load_before,
                 "load_avg_1min_after": os.getloadavg()[0] if hasattr(os, "getloadavg") else None},
        "rows": rows,
        "fastest_workers": fastest,
    }
    if args.json:
        runs = []
        if args.append and os.path.exists(args.json):
            with open(args.json) as f:
                runs = json.load(f).get("runs", [])
        runs.append(report)
        out = {"what": report["meta"]["what"], "default_workers": vector.DEFAULT_WORKERS, "runs": runs}
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
