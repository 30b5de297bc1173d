"""Cost of the faithful (PyBullet-like) dynamics: the env step of the pendulum and cheetah, default against plain
MuJoCo (``link_damping=0, joint_limits='mujoco'``; the cheetah also ``contacts='mujoco'`` and the fresh readout).

    python scripts/bench_fidelity.py --batch 32 --json runs/bench_fidelity_cpu.json

Each rate is agent-steps/s of ``VecEnv.step`` (a jitted ``lax.scan`` of ``--steps`` decisions), with and without
pixels. The two variants are timed alternately, ``--rounds`` times each, in one process, and the ratio is taken per
round (median reported): on a shared, noisy CPU only the side-by-side ratio means something.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics

import jax

import envs_mjx
from benchutil import timed

PLAIN = {"pendulum": {"link_damping": 0.0, "joint_limits": "mujoco"},
         "cheetah": {"link_damping": 0.0, "joint_limits": "mujoco", "contacts": "mujoco", "stale_link_poses": False,
                     "late_progress": False}}


def rollout_fn(name: str, batch: int, steps: int, pixels: bool, **options):
    venv = envs_mjx.make(name, num_envs=batch, check_actions=False, pixels=pixels, **options)
    state = jax.jit(venv.reset)(jax.random.PRNGKey(0))
    actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, batch, venv.action_size), minval=-1, maxval=1)

    @jax.jit
    def run(state, actions):
        return jax.lax.scan(lambda s, a: (venv.step(s, a), None), state, actions)[0]

    jax.block_until_ready(run(state, actions))  # compile
    return run, state, actions


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["pendulum", "cheetah"], choices=sorted(PLAIN))
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--pixels", nargs="+", default=["on", "off"], choices=["on", "off"])
    p.add_argument("--json", default=None)
    args = p.parse_args()
    out = {"device": str(jax.devices()[0]), "platform": platform.processor(), "batch": args.batch, "rows": []}
    for name in args.envs:
        for pix in args.pixels:
            fns = {"faithful": rollout_fn(name, args.batch, args.steps, pix == "on"),
                   "plain": rollout_fn(name, args.batch, args.steps, pix == "on", **PLAIN[name])}
            rates = {k: [] for k in fns}
            for _ in range(args.rounds):
                for k, (fn, state, actions) in fns.items():
                    rates[k].append(args.batch * args.steps / timed(fn, state, actions, repeats=args.repeats))
            ratios = [f / q for f, q in zip(rates["faithful"], rates["plain"])]
            row = {"env": name, "pixels": pix, "faithful_steps_per_s": statistics.median(rates["faithful"]),
                   "plain_steps_per_s": statistics.median(rates["plain"]),
                   "faithful_over_plain_time": 1 / statistics.median(ratios), "ratios": ratios}
            out["rows"].append(row)
            print(f"{name} pixels={pix}: faithful {row['faithful_steps_per_s']:.0f}/s, plain "
                  f"{row['plain_steps_per_s']:.0f}/s, faithful step time = {row['faithful_over_plain_time']:.3f} x "
                  "plain", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
