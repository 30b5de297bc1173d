"""Where the first call of an env's programs spends its time: lowering, XLA compilation, first run, per program, from
the smallest to the whole training step, printed as each finishes (so a run cut by a time limit still says which part).

    python scripts/probe_compile.py --envs maze --batch 32 --json runs/bench/probe_maze.json
    XLA_FLAGS=--xla_disable_hlo_passes=constant_folding python scripts/probe_compile.py --envs maze ...

Programs: ``render`` (one frame per agent, from a fresh state), ``reset`` (the vectorised reset), ``env_step`` (one
``VecEnv.step``), ``net_init`` (XSRL's parameters and optimiser states), ``train_step`` (one XSRL training step).
Written for the maze's GPU compile with XLA's fusion autotuner on (BENCHMARKS.md, "The maze's GPU compile").
"""

from __future__ import annotations

import argparse
import json
import os
import platform

import jax
import jax.numpy as jnp

import envs_mjx
from benchutil import first_call, write_json
from xsrl_jax.algos import xsrl
from xsrl_jax.algos import xsrl_epoch


def probe(name: str, batch: int, parts: list[str], out: list[dict], write) -> None:
    venv = envs_mjx.make(name, num_envs=batch, check_actions=False)
    cfg = xsrl.XSRLConfig(num_envs=batch, pi_batch_size=max(128, batch // 2))
    spec = xsrl.Spec(n_stack=venv.config.n_stack, action_dim=venv.action_size)
    key = jax.random.PRNGKey(0)
    state = None

    def one(tag, fn, *args):
        _, times, result = first_call(f"{name} B={batch} {tag}", jax.jit(fn), *args)
        out.append({"env": name, "batch": batch, "program": tag, **times})
        write()
        return result

    if "reset" in parts or "render" in parts or "env_step" in parts:
        state = one("reset", venv.reset, key)
    if "render" in parts:
        one("render", jax.vmap(venv.env.render), state.pipeline_state)
    if "env_step" in parts:
        a = jnp.zeros((batch, venv.action_size))
        one("env_step", venv.step, state, a)
    if "net_init" in parts:
        one("net_init", lambda k: xsrl.init(cfg, spec, k), key)
    if "train_step" in parts:
        carry = jax.jit(lambda k: xsrl_epoch.init_carry(venv, cfg, spec, k))(key)
        one("train_step", xsrl_epoch.make_step(venv, cfg, spec), carry)


def main() -> None:
    from envs_mjx import xla_flags

    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="*", default=["maze"], choices=envs_mjx.names())
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--parts", nargs="*", default=["reset", "render", "env_step", "net_init", "train_step"])
    p.add_argument("--json", default=None)
    args = p.parse_args()
    dev = jax.devices()[0]
    meta = {"device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}", "jax": jax.__version__,
            "python": platform.python_version(), "xla_flags": os.environ.get("XLA_FLAGS", "")}
    print(json.dumps(meta), flush=True)
    rows: list[dict] = []

    def write():
        if args.json:
            write_json(args.json, {"meta": meta, "rows": rows})

    for name in args.envs:
        probe(name, args.batch, args.parts, rows, write)


if __name__ == "__main__":
    main()
