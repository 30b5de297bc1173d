"""Cost of the faithful (PyBullet-like) dynamics: the env step of the pendulum and cheetah, default against plain
MuJoCo (``link_damping=0, joint_limits='mujoco'``; the cheetah also ``contacts='mujoco'`` and the fresh readout).

    python scripts/bench_fidelity.py --batch 32 --json runs/bench_fidelity_cpu.json

Variants: ``faithful`` (the default, ``envs_mjx.make(name)``), ``plain`` and, for the cheetah, ``bullet_physics``
(the default with its PyBullet-like physics options on: ``link_damping=0.04, joint_limits='bullet',
contacts='bullet'``; the cheetah's default is MuJoCo's contacts and soft limits with PyBullet's link damping and
the original's readout).
Each rate is agent-steps/s of ``VecEnv.step`` (a jitted ``lax.scan`` of ``--steps`` decisions), with and without
pixels. The variants are timed alternately, ``--rounds`` times each, in one process, and each one's time over
plain's is taken per round (median reported): on a shared, noisy CPU only the side-by-side ratio means something.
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
EXTRA = {"cheetah": {"bullet_physics": {"link_damping": 0.04, "joint_limits": "bullet", "contacts": "bullet"}}}


def rollout_fn(name: str, batch: int, steps: int, pixels: bool, **options):
    venv = envs_mjx.make(name, num_envs=batch, check_actions=False, pixels=pixels, **options)
    state = jax.jit(venv.reset)(jax.random.PRNGKey(0))
    actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, batch, venv.action_size), minval=-1, maxval=1)

    @jax.jit
    def run(state, actions):
        return jax.lax.scan(lambda s, a: (venv.step(s, a), None), state, actions)[0]

    jax.block_until_ready(run(state, actions))  # compile
    return run, state, actions


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        return f"{names[0]} x {len(names)}" if names else platform.processor()
    except OSError:
        return platform.processor()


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
    out = {"device": str(jax.devices()[0]), "platform": platform.processor(), "cpu": cpu_model(),
           "batch": args.batch, "steps": args.steps, "rounds": args.rounds, "repeats": args.repeats, "rows": []}
    for name in args.envs:
        for pix in args.pixels:
            options = {"faithful": {}, "plain": PLAIN[name], **EXTRA.get(name, {})}
            fns = {k: rollout_fn(name, args.batch, args.steps, pix == "on", **v) for k, v in options.items()}
            rates = {k: [] for k in fns}
            for _ in range(args.rounds):
                for k, (fn, state, actions) in fns.items():
                    rates[k].append(args.batch * args.steps / timed(fn, state, actions, repeats=args.repeats))
            row = {"env": name, "pixels": pix}
            for k in fns:
                ratios = [q / f for f, q in zip(rates[k], rates["plain"])]  # time of k over plain's, per round
                row[f"{k}_steps_per_s"] = statistics.median(rates[k])
                if k != "plain":
                    row[f"{k}_over_plain_time"] = statistics.median(ratios)
                    row[f"{k}_ratios"] = ratios
            out["rows"].append(row)
            print(f"{name} pixels={pix}: " + ", ".join(f"{k} {row[f'{k}_steps_per_s']:.0f}/s" for k in fns) + "; "
                  + ", ".join(f"{k} step time = {row[f'{k}_over_plain_time']:.3f} x plain" for k in fns
                              if k != "plain"), flush=True)
            if args.json:  # after every row: a run cut short keeps what it measured
                with open(args.json, "w") as f:
                    json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
