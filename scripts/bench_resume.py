"""What a resume costs: a short training run, then ``resume=true`` in a fresh process, per-epoch wall times.

    python scripts/bench_resume.py --json runs/bench_resume.json                       # this checkout
    python scripts/bench_resume.py --root /path/to/other/checkout --out /tmp/other     # another one, for an A/B

Both runs go through the CLI (``python -m xsrl_jax.train``) of the checkout ``--root`` with the tests' small config
(2 agents, 64-step epochs) on the pendulum: ``--first`` epochs, then ``resume=true`` up to ``--epochs``. The epoch
times come from the run's ``metrics.jsonl`` (``steps_per_s``); the first epoch of each process includes its traces
and compiles (from the persistent compile cache when it holds them), later ones should be the steady state.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time

EPOCH_STEPS = 64
SMALL = ["num_envs=2", "algo.pi_batch_size=8", "algo.min_pi_update=32", f"algo.epoch_steps={EPOCH_STEPS}",
         "video_every=0", "progress=false", "tensorboard=false", "recon_every=0"]


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", default=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                   help="the checkout whose CLI runs (default: this one)")
    p.add_argument("--out", default="/tmp/bench_resume", help="run directory (removed first)")
    p.add_argument("--env", default="pendulum")
    p.add_argument("--first", type=int, default=1, help="epochs before the resume")
    p.add_argument("--epochs", type=int, default=4, help="epochs in all")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if not 1 <= args.first < args.epochs:
        p.error(f"need 1 <= --first ({args.first}) < --epochs ({args.epochs})")
    shutil.rmtree(args.out, ignore_errors=True)
    base = [sys.executable, "-m", "xsrl_jax.train", f"env={args.env}", f"run_dir={args.out}",
            f"testset_dir={args.out}_testsets", *SMALL]
    walls = []
    for extra in ([f"max_epochs={args.first}"], [f"max_epochs={args.epochs}", "resume=true"]):
        t0 = time.perf_counter()
        r = subprocess.run(base + extra, cwd=args.root, capture_output=True, text=True)
        walls.append(time.perf_counter() - t0)
        if r.returncode:
            raise SystemExit(f"{' '.join(base + extra)} failed:\n{r.stderr[-3000:]}")
    with open(os.path.join(args.out, "metrics.jsonl")) as f:
        metrics = [json.loads(line) for line in f]
    out = {"root": args.root, "env": args.env, "first": args.first, "epochs": args.epochs,
           "run_wall_s": walls[0], "resume_wall_s": walls[1],
           "epoch_s": [round(EPOCH_STEPS / m["steps_per_s"], 2) for m in metrics]}
    print(json.dumps(out, indent=1))
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
