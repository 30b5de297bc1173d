"""SAC populations (xsrl_jax.sac_population) against solo Brax SAC (xsrl_jax.transfer.sac.train_sac), and their cost.

    python scripts/check_sac_population.py band --solo 0 1 2 3 4 --members 0 1 2 3 4 5 6 7 8 9 --json out.json
    python scripts/check_sac_population.py bench --members 1 4 10 --json bench.json

``band``: the ground-truth pendulum (50-decision episodes, 16 envs, 8 gradient steps per env step, 4,000 env
steps, 5 evaluations of 16 deterministic episodes): the learning curves of solo ``train_sac`` runs (``--solo``
seeds) and of one population (``--members`` seeds); per member, its largest distance to the solo run of the same
seed (where there is one) and whether its curve lies in the band [min, max] of the solo curves.

``bench``: the wall time of one population program per member count (``--members``): the first call of each
program (compile + run) and the steady time of a training epoch (``--epochs`` training steps of the transfer
config's shape: 125 envs, 16 gradient steps of batch 256 per env step), ground-truth pendulum.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import numpy as np

from xsrl_jax.training import compile_cache
from xsrl_jax.transfer import representations
from xsrl_jax.transfer import sac
from xsrl_jax.populations import sac as sp
from xsrl_jax.transfer.representations import ReprEnv


def pendulum(horizon: int) -> ReprEnv:
    env = representations.make_task_env("pendulum", pixels=False, task_horizon=horizon)
    return ReprEnv(env, representations.make_repr(env, {"name": "ground_truth"}))


def band(args) -> dict:
    renv = pendulum(50)
    scfg = sac.SACConfig(num_timesteps=4000, num_envs=16, grad_updates_per_step=8, min_replay_size=800,
                         max_replay_size=4000, num_evals=5, num_eval_envs=16)
    solo, solo_time = {}, {}
    for s in args.solo:
        curve, t = [], time.perf_counter()
        sac.train_sac(renv, scfg, s, lambda step, m: curve.append((int(step), float(m["eval/episode_score"]))))
        solo[s], solo_time[s] = curve, time.perf_counter() - t
        print(f"solo seed {s}: {curve} ({solo_time[s]:.0f} s)", flush=True)
    pop = {s: [] for s in args.members}
    t = time.perf_counter()

    def progress(step, ms):
        for s, m in zip(args.members, ms):
            pop[s].append((int(step), float(m["eval/episode_score"])))

    sp.train(renv, scfg, args.members, progress_fn=progress)
    pop_time = time.perf_counter() - t
    steps = [x for x, _ in next(iter(solo.values()))]
    lo = np.min([[y for _, y in c] for c in solo.values()], 0)
    hi = np.max([[y for _, y in c] for c in solo.values()], 0)
    rows = []
    for s, c in pop.items():
        y = np.array([v for _, v in c])
        assert [x for x, _ in c] == steps, (c, steps)
        row = {"seed": s, "curve": y.tolist(), "in_band": ((y >= lo) & (y <= hi)).tolist(),
               "in_band_after_training": bool(np.all((y[1:] >= lo[1:]) & (y[1:] <= hi[1:])))}
        if s in solo:
            row["max_abs_diff_to_solo"] = float(np.max(np.abs(y - np.array([v for _, v in solo[s]]))))
        rows.append(row)
        print(row, flush=True)
    return {"env_steps": steps, "band_lo": lo.tolist(), "band_hi": hi.tolist(), "solo": solo, "solo_time_s": solo_time,
            "population_time_s": pop_time, "members": rows, "config": repr(scfg)}


def bench(args) -> dict:
    renv = pendulum(50)
    per = 125
    scfg = sac.SACConfig(num_timesteps=per * (2 + 2 * args.epochs), num_envs=per, grad_updates_per_step=16,
                         batch_size=256, min_replay_size=2 * per, max_replay_size=10_000, num_evals=3,
                         num_eval_envs=10)
    out = []
    for n in args.members:
        progs = sp.make_programs(renv, scfg)
        seeds = list(range(n))
        fz = sp.stack([renv.repr.frozen] * n)
        t = time.perf_counter()
        state = jax.block_until_ready(progs.init(jax.numpy.stack([sp.seed_key(s) for s in seeds]), fz))
        state = jax.block_until_ready(progs.prefill(state, fz))
        t_init = time.perf_counter() - t
        t = time.perf_counter()
        state, m = jax.block_until_ready(progs.epoch(state, fz))
        t_first = time.perf_counter() - t
        t = time.perf_counter()
        state, m = jax.block_until_ready(progs.epoch(state, fz))
        t_epoch = time.perf_counter() - t
        row = {"members": n, "init_prefill_first_call_s": t_init, "epoch_first_call_s": t_first,
               "epoch_s": t_epoch, "gradient_steps_per_member": progs.steps.training_steps_per_epoch * 16,
               "member_gradient_steps_per_s": n * progs.steps.training_steps_per_epoch * 16 / t_epoch}
        out.append(row)
        print(row, flush=True)
        if args.json:  # after every row: a run cut by a time limit keeps what it measured
            with open(args.json, "w") as f:
                json.dump({"config": repr(scfg), "rows": out, "partial": True}, f, indent=1)
    base = out[0]["epoch_s"]
    for r in out:
        r["epoch_time_vs_first"] = r["epoch_s"] / base
    return {"config": repr(scfg), "rows": out}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("band", "bench"))
    p.add_argument("--solo", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--members", type=int, nargs="+", default=None)
    p.add_argument("--epochs", type=int, default=4, help="bench: training steps per epoch")
    p.add_argument("--json", default=None)
    p.add_argument("--compile-cache", default="~/.cache/xsrl_jax/jax")
    args = p.parse_args()
    if args.members is None:
        args.members = list(range(10)) if args.what == "band" else [1, 4, 10]
    compile_cache.enable(args.compile_cache)
    res = (band if args.what == "band" else bench)(args)
    res["machine"] = {"platform": platform.platform(), "cpus": os.cpu_count(), "jax": jax.__version__,
                      "devices": [str(d) for d in jax.devices()], "load": os.getloadavg()}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
