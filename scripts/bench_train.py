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

Formulations: ``--impl`` takes one or more of auto and ``xsrl_jax.config.IMPLS`` (lax fast matmul); each is timed
solo and at each population size (a population's impl as ``population.members_config`` gives it: auto is the
members' formulation, an explicit one is kept; a population program already timed under another ``--impl`` is not
built again, its row says ``reused_from``). ``--no-solo`` skips the solo env/nets/train programs (populations only;
no time vs solo then). ``--profile`` traces one more call of each timed training program (solo train and each
population) with ``jax.profiler.trace`` (under ``--profile-dir``, a temporary folder by default) and adds to its row
``profile``: device kernels (XLA ops on CPU) and copies per step, the busy fraction of the device (union of its op
intervals over their span, and over the traced call's host time) and the top 10 ops (``benchutil.profile_summary``
says which events count on each backend). The last table has a line per program: env, B, impl, M (solo: the solo
train program), ms/step, member-steps/s (the population's: M * steps / t), time vs solo (and the profile's kernels
per step and busy fraction). One GPU command for the whole table:

    python scripts/bench_train.py --envs maze --batch 32 --steps 256 --members 1 5 16 --impl lax matmul --no-solo \
        --profile --json pop.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import tempfile
import time

import jax

import envs_mjx
import benchutil
from benchutil import timed
import jax.numpy as jnp

from xsrl_jax.algos import xsrl, xsrl_epoch
from xsrl_jax.config import IMPLS
from xsrl_jax.populations import xsrl as population

PRECISIONS = ["default", "float32", "tensorfloat32", "bfloat16"]
IMPL_CHOICES = ["auto", *IMPLS]


def profile_line(p: dict, n_top: int = 3) -> str:
    """A row's ``profile`` on one line."""
    if "error" in p:
        return f"profile failed: {p['error']}"
    copies = "" if p.get("memcpy_per_step") is None else f", copies/step {p['memcpy_per_step']:.1f}"
    of_call = "" if p.get("busy_fraction_of_call") is None else f" ({p['busy_fraction_of_call']:.2f} of the call)"
    top = ", ".join(f"{t['name']} {100 * t['share']:.0f}% x{t['count']}" for t in p["top"][:n_top])
    return (f"{p['backend']} ops/step {p['kernels_per_step']:.1f}{copies}, busy {p['busy_fraction']:.2f}{of_call}; "
            f"top: {top}")


def profiled(label: str, profile_dir: str | None, fn, *args, steps: int) -> dict | None:
    """``benchutil.trace_call`` of one more call of the compiled ``fn`` into ``profile_dir/label`` (None without
    ``profile_dir``); a failed trace or parse is the row's ``{"error": ...}``, not the end of the run."""
    if profile_dir is None:
        return None
    try:
        trace_dir = os.path.join(profile_dir, re.sub(r"\W+", "_", label))
        p = benchutil.trace_call(fn, *args, steps=steps, trace_dir=trace_dir)
    except Exception as e:  # noqa: BLE001 (the timings measured so far are kept)
        p = {"error": f"{type(e).__name__}: {e}"}
    print(f"  [{label}] {profile_line(p)}", flush=True)
    return p


def bench(name: str, batch: int, steps: int, repeats: int, impl: str, members=(), freeze: str = "where",
          solo: bool = True, profile_dir: str | None = None, done: dict | None = None,
          report=lambda partial: None) -> dict:
    """One row (env, B, impl): the solo rates (unless not ``solo``) and each population size of ``members``;
    ``report`` gets the row so far after the solo rates and after each population size. ``done`` maps population
    programs already timed ((env, B, members impl, M, freeze) -> row) to their rows, filled as they are timed."""
    if impl not in IMPL_CHOICES:
        raise ValueError(f"impl must be one of {IMPL_CHOICES}, got {impl!r}")
    done = {} if done is None else done
    venv = envs_mjx.make(name, num_envs=batch, check_actions=False)
    cfg = xsrl.XSRLConfig(num_envs=batch, impl=impl, pi_batch_size=max(128, batch // 2))
    spec = xsrl.Spec(n_stack=venv.config.n_stack, action_dim=venv.action_size)
    tag = f"{name} B={batch} {impl}"
    out = {"impl": impl, "pi_sampling": cfg.pi_sampling, "pi_update": cfg.pi_update}
    t_train = None
    if solo:
        out.update(bench_solo(tag, venv, cfg, spec, batch, steps, repeats, profile_dir, done, ("env", name, batch)))
        t_train = out["train_ms"] * steps / 1e3
        report(out)
    if members:
        out["population"] = []
        pop_impl = population.members_config(cfg).impl
        for m in members:
            key = (name, batch, pop_impl, m, freeze)
            if key in done:  # the same program under another --impl (auto is the members' formulation)
                row = {k: v for k, v in done[key].items() if k != "vs_solo_time"}
                row.update(reused_from=done[key]["requested_impl"], requested_impl=impl,
                           vs_solo_time=row["ms_per_step"] * steps / 1e3 / t_train if t_train else None)
                print(f"  [{tag}] M={m}: the {pop_impl} population as timed for --impl {row['reused_from']}",
                      flush=True)
            else:
                row = bench_population(tag, venv, cfg, spec, steps, repeats, m, freeze, t_train, profile_dir)
                row["requested_impl"] = impl
                done[key] = row
            out["population"].append(row)
            report(out)
    return out


def bench_solo(tag, venv, cfg, spec, batch, steps, repeats, profile_dir, done, env_key) -> dict:
    """The solo rates of one config: env alone (the same program for every impl: timed once, kept in
    ``done[env_key]``), networks alone, training (profiled with ``profile_dir``)."""
    t = time.perf_counter()
    carry = jax.block_until_ready(jax.jit(lambda k: xsrl_epoch.init_carry(venv, cfg, spec, k))(jax.random.PRNGKey(0)))
    init_s = time.perf_counter() - t
    print(f"  [{tag}] init_carry (compile + run) {init_s:.1f} s", flush=True)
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

    def first_call(what, fn, *args):  # lower / compile / first run timed apart (compile times are part of the report)
        compiled, times, _ = benchutil.first_call(f"{tag} {what}", fn, *args)
        first.update({f"{what}_{k}": v for k, v in times.items()})
        return compiled

    if env_key in done:
        t_env, env_first = done[env_key]
        first.update(env_first)
    else:
        env_c = first_call("env", env_only, carry.env_state, actions)
        t_env = timed(env_c, carry.env_state, actions, repeats=repeats)
        done[env_key] = t_env, dict(first)
    nets_c = first_call("nets", nets_only, carry.xsrl, o, carry.s, a)
    t_nets = timed(nets_c, carry.xsrl, o, carry.s, a, repeats=repeats)
    train_c = first_call("train", train, carry)
    t_train = timed(train_c, carry, repeats=repeats)
    out = {"train_steps_per_s": steps / t_train, "train_agent_steps_per_s": batch * steps / t_train,
           "env_steps_per_s": steps / t_env, "nets_steps_per_s": steps / t_nets,
           "train_ms": 1e3 * t_train / steps, "env_ms": 1e3 * t_env / steps, "nets_ms": 1e3 * t_nets / steps,
           "init_first_call_s": init_s, **first}
    p = profiled(f"{tag} train", profile_dir, train_c, carry, steps=steps)
    if p is not None:
        out["profile"] = p
    return out


def bench_population(tag, venv, cfg, spec, steps, repeats, members, freeze, t_solo, profile_dir=None) -> dict:
    """``steps`` training steps of ``members`` members (seeds 0..M-1) as one vmapped, jitted scan (the networks'
    ``impl`` as a population takes it: ``population.members_config``); ``vs_solo_time`` None without ``t_solo``."""
    init = jax.jit(lambda k: xsrl_epoch.init_carry(venv, cfg, spec, k))
    mcfg = population.members_config(cfg)
    step = xsrl_epoch.make_step(venv, mcfg, spec)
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
    label = f"{tag} M={members} {freeze}"
    c, times, _ = benchutil.first_call(label, jax.jit(epoch), pop, active, {})
    t = timed(c, pop, active, {}, repeats=repeats)
    row = {"members": members, "impl": mcfg.impl, "freeze": freeze, "member_steps_per_s": steps / t,
           "population_steps_per_s": members * steps / t,
           "population_agent_steps_per_s": members * cfg.num_envs * steps / t,
           "ms_per_step": 1e3 * t / steps, "vs_solo_time": t / t_solo if t_solo else None,
           "carry_bytes_per_member": population.bytes_per_member(pop), **{f"pop_{k}": v for k, v in times.items()}}
    vs = "" if t_solo is None else f", time vs solo {row['vs_solo_time']:.2f}x"
    print(f"  [{tag}] M={members} ({mcfg.impl}): {row['ms_per_step']:.1f} ms/step, member steps/s "
          f"{row['member_steps_per_s']:.2f}, population steps/s {row['population_steps_per_s']:.2f}{vs}, carry "
          f"{row['carry_bytes_per_member'] / 2**20:.1f} MiB/member", flush=True)
    p = profiled(label, profile_dir, c, pop, active, {}, steps=steps)
    if p is not None:
        row["profile"] = p
    return row


def table(rows: list, steps: int) -> list:
    """The last table's lines: one per timed training program of ``rows`` (the JSON's)."""
    head = (f"{'env':9s} {'B':>5s} {'impl':11s} {'M':>5s} {'ms/step':>9s} {'member-steps/s':>14s} {'vs solo':>8s} "
            f"{'ops/step':>9s} {'busy':>5s}")
    lines = [head]

    def line(r, impl, m, ms, vs, prof):
        ops = busy = ""
        if prof and "error" not in prof:
            ops, busy = f"{prof['kernels_per_step']:.1f}", f"{prof['busy_fraction']:.2f}"
        member_steps = (1 if m == "solo" else m) * 1e3 / ms  # M * steps / t
        vs = "" if vs is None else f"{vs:.2f}x"
        lines.append(f"{r['env']:9s} {r['batch']:5d} {impl:11s} {m!s:>5s} {ms:9.2f} {member_steps:14.1f} {vs:>8s} "
                     f"{ops:>9s} {busy:>5s}")
    for r in rows:
        if "train_ms" in r:
            line(r, r["impl"], "solo", r["train_ms"], 1.0, r.get("profile"))
        for p in r.get("population", []):
            impl = p["impl"] if p["impl"] == r["impl"] else f"{r['impl']}>{p['impl']}"
            line(r, impl, p["members"], p["ms_per_step"], p["vs_solo_time"], p.get("profile"))
    return lines


def main() -> None:
    from envs_mjx import xla_flags

    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="*", default=envs_mjx.names(), choices=envs_mjx.names())
    p.add_argument("--batch", nargs="*", type=int, default=[32])
    p.add_argument("--steps", type=int, default=64)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--impl", nargs="+", default=["auto"], choices=IMPL_CHOICES,
                   help="convolution formulations, each timed solo and at each population size")
    p.add_argument("--matmul-precision", default=None, choices=PRECISIONS,
                   help="jax_default_matmul_precision for the whole step (default: JAX's, TF32 on recent GPUs)")
    p.add_argument("--members", nargs="*", type=int, default=[],
                   help="population sizes M to time as one vmapped program (e.g. 1 4 16 32)")
    p.add_argument("--freeze", default="where", choices=["where", "cond"],
                   help="how a population keeps frozen members: a select after the epoch, or a lax.cond per member")
    p.add_argument("--no-solo", action="store_true", help="skip the solo env/nets/train programs (populations only)")
    p.add_argument("--profile", action="store_true",
                   help="trace one more call of each training program and add its device profile to the row")
    p.add_argument("--profile-dir", default=None, help="where the traces go (default: a new temporary folder)")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    for flag, values in (("--batch", args.batch), ("--members", args.members), ("--steps", [args.steps]),
                         ("--repeats", [args.repeats])):
        bad = [v for v in values if v < 1]
        if bad:
            p.error(f"{flag} takes integers >= 1, got {bad}")
    if args.no_solo and not args.members:
        p.error("--no-solo times populations only: give --members (e.g. --members 1 5 16)")
    impls = list(dict.fromkeys(args.impl))
    profile_dir = None
    if args.profile:
        profile_dir = args.profile_dir or tempfile.mkdtemp(prefix="bench_train_profile_")
        print(f"traces under {profile_dir}", flush=True)
    if args.matmul_precision:
        jax.config.update("jax_default_matmul_precision", args.matmul_precision)
    dev = jax.devices()[0]
    meta = {"device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}", "jax": jax.__version__,
            "python": platform.python_version(), "steps": args.steps, "impl": impls, "solo": not args.no_solo,
            "profile": args.profile, "matmul_precision": args.matmul_precision or "default",
            "xla_flags": os.environ.get("XLA_FLAGS", "")}
    print(json.dumps(meta))
    if not args.no_solo:
        print(f"{'env':9s} {'B':>5s} {'impl':6s} {'train ms':>9s} {'env ms':>8s} {'nets ms':>8s} {'train/env':>9s} "
              f"{'train steps/s':>13s} {'agent-steps/s':>14s}")
    rows, done = [], {}
    for name in args.envs:
        for batch in args.batch:
            for impl in impls:
                def report(partial):  # a run cut by a time limit keeps what it measured
                    if args.json:
                        benchutil.write_json(args.json, {"meta": meta, "rows": rows + [{"env": name, "batch": batch,
                                                                                          **partial}]})
                r = bench(name, batch, args.steps, args.repeats, impl, args.members, args.freeze,
                          solo=not args.no_solo, profile_dir=profile_dir, done=done, report=report)
                rows.append({"env": name, "batch": batch, **r})
                if "train_ms" in r:
                    print(f"{name:9s} {batch:5d} {impl:6s} {r['train_ms']:9.1f} {r['env_ms']:8.1f} "
                          f"{r['nets_ms']:8.1f} {r['train_ms'] / r['env_ms']:9.2f} {r['train_steps_per_s']:13.1f} "
                          f"{r['train_agent_steps_per_s']:14,.0f}", flush=True)
    if args.json:
        benchutil.write_json(args.json, {"meta": meta, "rows": rows})
    print(f"\n{args.steps} steps a call; M: population size (solo: the solo training program); member-steps/s: "
          f"M * steps / t; ops/step, busy: --profile's device kernels (XLA ops on CPU) per step, busy fraction")
    for ln in table(rows, args.steps):
        print(ln, flush=True)
    if args.profile:
        for r in rows:
            for what, prof in ([("solo", r["profile"])] if "profile" in r else []) + [
                    (f"M={q['members']} {q['impl']}", q["profile"]) for q in r.get("population", []) if "profile" in q]:
                print(f"{r['env']} B={r['batch']} {r['impl']} {what}: {profile_line(prof, n_top=10)}", flush=True)


if __name__ == "__main__":
    main()
