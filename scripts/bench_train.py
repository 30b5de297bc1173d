"""XSRL training speed next to the env alone and the networks alone, at the same number of agents B.

    python scripts/bench_train.py --envs cheetah --batch 32 --steps 64 --json runs/bench_train_cpu.json   # CPU
    python scripts/bench_train.py --batch 32 256 1024 4096 --steps 512 --json runs/bench/bench_train.json  # GPU

Rates (after compilation; median of ``--repeats`` timed calls of a jitted ``lax.scan`` over ``--steps`` steps):
- ``train``: XSRL training steps/s (``xsrl_epoch.make_step``: act, env step, the (phi, omega) Adam step, the intrinsic
  sampling every ``pi_sampling`` steps and the policy update every ``pi_update`` steps, state resets);
- ``env``: ``VecEnv.step`` alone with random actions;
- ``nets``: the (phi, omega) forward + backward + Adam step alone on a fixed batch of B transitions.
The timed window starts at step 0, so it contains steps/64 samplings (and, with --steps 512, one policy update).

Populations (``--members 1 4 16 32``): the same ``--steps`` training steps of M independent members (seeds) as one
jitted ``jax.vmap`` of the training scan (``xsrl_jax.populations.xsrl.vmap_epoch``, frozen members selected back), per
member and for the whole population (steps/s of one member, M times that for the population), next to the solo
rate; ``--freeze cond`` times a ``lax.cond`` per member instead of the select (under vmap both lower to a select).

    python scripts/bench_train.py --envs pendulum maze --batch 4 --steps 64 --members 1 2 4
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax

import envs_mjx
import benchutil
from benchutil import timed
import jax.numpy as jnp

from xsrl_jax import nets as networks
from xsrl_jax.populations import xsrl as population
from xsrl_jax.algos import xsrl
from xsrl_jax.algos import xsrl_epoch

PRECISIONS = ["default", "float32", "tensorfloat32", "bfloat16"]


def bench(name: str, batch: int, steps: int, repeats: int, impl: str, members=(), freeze: str = "where",
          report=lambda partial: None) -> dict:
    """One row; ``report`` gets the row so far after the solo rates and after each population size."""
    venv = envs_mjx.make(name, num_envs=batch, check_actions=False)
    cfg = xsrl.XSRLConfig(num_envs=batch, impl=impl, pi_batch_size=max(128, batch // 2))
    spec = xsrl.Spec(n_stack=venv.config.n_stack, action_dim=venv.action_size)
    t = time.perf_counter()
    carry = jax.block_until_ready(jax.jit(lambda k: xsrl_epoch.init_carry(venv, cfg, spec, k))(jax.random.PRNGKey(0)))
    init_s = time.perf_counter() - t
    print(f"  [{name} B={batch}] init_carry (compile + run) {init_s:.1f} s", flush=True)
    step = xsrl_epoch.make_step(venv, cfg, spec)

    @jax.jit
    def train(carry):
        return jax.lax.scan(lambda c, _: step(c), carry, None, length=steps)[0]

    actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, batch, venv.action_size), minval=-1, maxval=1)

    @jax.jit
    def env_only(state, actions):
        return jax.lax.scan(lambda s, a: (venv.step(s, a), None), state, actions)[0]

    nets = xsrl.make_nets(cfg, spec)
    o = xsrl.pixels_to_input(carry.env_state.obs["pixels"])
    a = actions[0]

    @jax.jit
    def nets_only(st, o, s, a):  # the batch as arguments: closed over, XLA constant-folds through it at compile time
        def body(st, _):
            st, loss, _ = xsrl.srl_update(nets, cfg, spec.n_stack, st, o, s, a, o)
            return st, loss
        return jax.lax.scan(body, st, None, length=steps)

    first = {}

    def first_call(tag, fn, *args):  # lower / compile / first run timed apart (compile times are part of the report)
        compiled, times, _ = benchutil.first_call(f"{name} B={batch} {tag}", fn, *args)
        first.update({f"{tag}_{k}": v for k, v in times.items()})
        return compiled

    env_c = first_call("env", env_only, carry.env_state, actions)
    t_env = timed(env_c, carry.env_state, actions, repeats=repeats)
    nets_c = first_call("nets", nets_only, carry.xsrl, o, carry.s, a)
    t_nets = timed(nets_c, carry.xsrl, o, carry.s, a, repeats=repeats)
    train_c = first_call("train", train, carry)
    t_train = timed(train_c, carry, repeats=repeats)
    out = {"train_steps_per_s": steps / t_train, "train_agent_steps_per_s": batch * steps / t_train,
            "env_steps_per_s": steps / t_env, "nets_steps_per_s": steps / t_nets,
            "train_ms": 1e3 * t_train / steps, "env_ms": 1e3 * t_env / steps, "nets_ms": 1e3 * t_nets / steps,
            "pi_sampling": cfg.pi_sampling, "pi_update": cfg.pi_update,
            "impl": networks.resolve_impl(impl), "init_first_call_s": init_s, **first}
    report(out)
    if members:
        out["population"] = []
        for m in members:
            out["population"].append(bench_population(name, batch, venv, cfg, spec, steps, repeats, m, freeze,
                                                       t_train))
            report(out)
    return out


def bench_population(name, batch, venv, cfg, spec, steps, repeats, members, freeze, t_solo) -> dict:
    """``steps`` training steps of ``members`` members (seeds 0..M-1) as one vmapped, jitted scan (the networks'
    ``impl`` as a population takes it: ``population.members_config``)."""
    init = jax.jit(lambda k: xsrl_epoch.init_carry(venv, cfg, spec, k))
    step = xsrl_epoch.make_step(venv, population.members_config(cfg), spec)
    pop = population.stack([init(jax.random.PRNGKey(i)) for i in range(members)])

    def solo(carry, hyper):
        return jax.lax.scan(lambda c, _: step(c), carry, None, length=steps)

    if freeze == "where":
        epoch = population.vmap_epoch(solo, lambda logs: logs["loss_next_obs"])
    else:  # a lax.cond per member on its active flag
        def epoch(pop, active, hyper):
            dummy = jax.eval_shape(lambda c: solo(c, {})[1], population.member(pop, 0))

            def one(a, c):
                return jax.lax.cond(a, lambda c: solo(c, {}), lambda c: (c, jax.tree.map(
                    lambda d: jnp.zeros(d.shape, d.dtype), dummy)), c)
            new, logs = jax.vmap(one)(active, pop)
            return new, logs, jnp.all(jnp.isfinite(logs["loss_next_obs"]), axis=1)
    active = jnp.ones(members, bool).at[members - 1].set(members == 1)  # the last member frozen (unless alone)
    c, times, _ = benchutil.first_call(f"{name} B={batch} M={members} {freeze}", jax.jit(epoch), pop, active, {})
    t = timed(c, pop, active, {}, repeats=repeats)
    row = {"members": members, "freeze": freeze, "member_steps_per_s": steps / t,
           "population_steps_per_s": members * steps / t, "population_agent_steps_per_s": members * batch * steps / t,
           "ms_per_step": 1e3 * t / steps, "vs_solo_time": t / t_solo,
           "carry_bytes_per_member": population.bytes_per_member(pop), **{f"pop_{k}": v for k, v in times.items()}}
    print(f"  [{name} B={batch}] M={members}: {row['ms_per_step']:.1f} ms/step, member steps/s "
          f"{row['member_steps_per_s']:.2f}, population steps/s {row['population_steps_per_s']:.2f}, time vs solo "
          f"{row['vs_solo_time']:.2f}x, carry {row['carry_bytes_per_member'] / 2**20:.1f} MiB/member", flush=True)
    return row


def main() -> None:
    from envs_mjx import xla_flags

    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="*", default=envs_mjx.names(), choices=envs_mjx.names())
    p.add_argument("--batch", nargs="*", type=int, default=[32])
    p.add_argument("--steps", type=int, default=64)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--impl", default="auto", choices=["auto", "lax", "fast"])
    p.add_argument("--matmul-precision", default=None, choices=PRECISIONS,
                   help="jax_default_matmul_precision for the whole step (default: JAX's, TF32 on recent GPUs)")
    p.add_argument("--members", nargs="*", type=int, default=[],
                   help="population sizes M to time as one vmapped program (e.g. 1 4 16 32)")
    p.add_argument("--freeze", default="where", choices=["where", "cond"],
                   help="how a population keeps frozen members: a select after the epoch, or a lax.cond per member")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    if args.matmul_precision:
        jax.config.update("jax_default_matmul_precision", args.matmul_precision)
    dev = jax.devices()[0]
    meta = {"device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}", "jax": jax.__version__,
            "python": platform.python_version(), "steps": args.steps, "impl": args.impl,
            "matmul_precision": args.matmul_precision or "default", "xla_flags": os.environ.get("XLA_FLAGS", "")}
    print(json.dumps(meta))
    print(f"{'env':9s} {'B':>5s} {'train ms':>9s} {'env ms':>8s} {'nets ms':>8s} {'train/env':>9s} "
          f"{'train steps/s':>13s} {'agent-steps/s':>14s}")
    rows = []
    for name in args.envs:
        for batch in args.batch:
            def report(partial):  # a run cut by a time limit keeps what it measured
                if args.json:
                    benchutil.write_json(args.json, {"meta": meta, "rows": rows + [{"env": name, "batch": batch,
                                                                                      **partial}]})
            r = bench(name, batch, args.steps, args.repeats, args.impl, args.members, args.freeze, report)
            rows.append({"env": name, "batch": batch, **r})
            print(f"{name:9s} {batch:5d} {r['train_ms']:9.1f} {r['env_ms']:8.1f} {r['nets_ms']:8.1f} "
                  f"{r['train_ms'] / r['env_ms']:9.2f} {r['train_steps_per_s']:13.1f} "
                  f"{r['train_agent_steps_per_s']:14,.0f}", flush=True)
            for p in r.get("population", []):
                print(f"{'':9s} {'':5s} M={p['members']:<4d} {p['ms_per_step']:9.1f} ms/step, population steps/s "
                      f"{p['population_steps_per_s']:9.1f}, time vs solo {p['vs_solo_time']:5.2f}x", flush=True)


if __name__ == "__main__":
    main()
