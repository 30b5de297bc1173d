"""Does the timing loop change the (phi, omega) Adam step's time? ``xsrl.srl_update`` at B (default 32, maze shapes),
same process, variants interleaved over 4 rounds, ms per step:
(a) one jitted call per step (as ``bench_networks.py``), (b) a ``lax.scan`` with the batch closed over (as
``bench_train.py``'s ``nets``), (c) a ``lax.scan`` with the batch as arguments (as training).

    python scripts/bench_nets_loop.py [B]
"""

from __future__ import annotations

import json
import sys
import time

import jax

from xsrl_jax.algos import xsrl

K, ROUNDS = 8, 4  # steps per timed call, interleaved rounds


def main() -> None:
    B = int(sys.argv[1]) if len(sys.argv) > 1 else 32
    cfg = xsrl.XSRLConfig(num_envs=B)
    spec = xsrl.Spec(n_stack=3, action_dim=2)
    nets = xsrl.make_nets(cfg, spec)
    st0 = xsrl.init(cfg, spec, jax.random.PRNGKey(0))
    ks = jax.random.split(jax.random.PRNGKey(1), 4)
    o = jax.random.uniform(ks[0], (B, 64, 64, 9))
    o2 = jax.random.uniform(ks[3], (B, 64, 64, 9))
    s = 0.02 * jax.random.normal(ks[1], (B, cfg.state_dim))
    a = jax.random.uniform(ks[2], (B, 2), minval=-1, maxval=1)

    def update(st, o, s, a, o2):
        return xsrl.srl_update(nets, cfg, spec.n_stack, st, o, s, a, o2)[:2]

    one = jax.jit(update)
    scan_closed = jax.jit(lambda st: jax.lax.scan(lambda c, _: update(c, o, s, a, o2), st, None, length=K))
    scan_args = jax.jit(lambda st, *x: jax.lax.scan(lambda c, _: update(c, *x), st, None, length=K))

    def t_one(st):
        t = time.perf_counter()
        for _ in range(K):
            st, loss = one(st, o, s, a, o2)
        jax.block_until_ready(loss)
        return (time.perf_counter() - t) / K

    def t_closed(st):
        t = time.perf_counter()
        jax.block_until_ready(scan_closed(st))
        return (time.perf_counter() - t) / K

    def t_args(st):
        t = time.perf_counter()
        jax.block_until_ready(scan_args(st, o, s, a, o2))
        return (time.perf_counter() - t) / K

    fns = {"one_call_per_step": t_one, "scan_closed_over": t_closed, "scan_args": t_args}
    for f in fns.values():
        f(st0)  # compile
    res: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(ROUNDS):
        for k, f in fns.items():
            res[k].append(round(1e3 * f(st0), 1))
    print(json.dumps({"B": B, "ms_per_step": res, "min": {k: min(v) for k, v in res.items()}}))


if __name__ == "__main__":
    main()
