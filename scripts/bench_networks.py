"""Speed of the XSRL phi+omega Adam step (Eq. 10, one step per env step) for each convolution formulation.

    python scripts/bench_networks.py                       # B=32, n_stack=3, S=20, A=6; impl lax, fast, auto
    python scripts/bench_networks.py --impls fast --layers # also time every conv layer alone (fwd and fwd+bwd)
    python scripts/bench_networks.py --layers --skip-steps --batch 8 --members 2   # the layers under vmap (members)

Step = loss and grads of sum_pixels (sigmoid(omega(gamma(cat(alpha(o_t), beta(cat(s_t, a_t)))))) - o_next)^2,
mean over the batch, / n_stack; then optax.adam(1e-4). Jitted with donated state; the time printed is the min over
``--repeats`` calls after one compile call, the formulations timed in interleaved rounds (fairer on a shared machine).
The original PyTorch code's time for the same step is in BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from xsrl_jax import nets as N
from xsrl_jax.algos import xsrl

from benchutil import timed, write_json


def min_time(fn, *args, repeats: int) -> float:
    return timed(fn, *args, repeats=repeats, reduce=min)


def make_step(nets: N.Networks, n_stack: int, opt: optax.GradientTransformation):
    def loss_fn(params, o_t, s_t, a_t, o_next):
        z = nets.alpha.apply(params["alpha"], o_t)
        b = nets.beta.apply(params["beta"], jnp.concatenate([s_t, a_t], -1))
        s_next = nets.gamma.apply(params["gamma"], jnp.concatenate([z, b], -1))
        o_hat = jax.nn.sigmoid(nets.omega.apply(params["omega"], s_next))
        return jnp.mean(jnp.sum((o_hat - o_next) ** 2, axis=(1, 2, 3))) / n_stack

    def step(params, opt_state, o_t, s_t, a_t, o_next):
        loss, grads = jax.value_and_grad(loss_fn)(params, o_t, s_t, a_t, o_next)
        updates, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    return jax.jit(step, donate_argnums=(0, 1))


def build_step(impl: str, batch: int, n_stack: int, s: int, a: int):
    """A compiled step for ``impl`` and its state: (step, [params, opt_state], args, compile seconds)."""
    cfg, spec = xsrl.XSRLConfig(state_dim=s, impl=impl), xsrl.Spec(n_stack=n_stack, action_dim=a)
    nets, st = xsrl.make_nets(cfg, spec), xsrl.init(cfg, spec, jax.random.PRNGKey(0))
    params = {**st.phi, "omega": st.omega}
    opt = optax.adam(1e-4)
    opt_state = opt.init(params)
    ks = jax.random.split(jax.random.PRNGKey(1), 4)
    o_t = jax.random.uniform(ks[0], (batch, 64, 64, 3 * n_stack))
    o_next = jax.random.uniform(ks[1], (batch, 64, 64, 3 * n_stack))
    s_t = 0.02 * jax.random.normal(ks[2], (batch, s))
    a_t = jax.random.uniform(ks[3], (batch, a), minval=-1, maxval=1)
    step = make_step(nets, n_stack, opt)
    t0 = time.perf_counter()
    params, opt_state, loss = step(params, opt_state, o_t, s_t, a_t, o_next)
    jax.block_until_ready(loss)
    return step, [params, opt_state], (o_t, s_t, a_t, o_next), time.perf_counter() - t0


def bench_steps(impls, batch, n_stack, s, a, repeats, lax_repeats) -> dict[str, dict]:
    """Min seconds per step of each impl, timed in interleaved rounds (fairer on a shared, noisy machine)."""
    built = {impl: build_step(impl, batch, n_stack, s, a) for impl in impls}
    times: dict[str, list[float]] = {impl: [] for impl in impls}
    for r in range(repeats):
        for impl, (step, state, args, _) in built.items():
            if impl == "lax" and jax.default_backend() == "cpu" and r >= lax_repeats:
                continue
            t = time.perf_counter()
            params, opt_state, loss = step(*state, *args)
            jax.block_until_ready(loss)
            times[impl].append(time.perf_counter() - t)
            state[:] = [params, opt_state]
            assert np.isfinite(float(loss))
    return {
        impl: {"ms_per_step": 1e3 * min(times[impl]), "ms_all": [round(1e3 * t, 1) for t in times[impl]],
               "compile_and_first_s": built[impl][3]}
        for impl in impls
    }


LAYERS = [  # name, input shape (without batch), kernel shape, lax formulation, fast formulation
    ("alpha conv1 s2 64x64x9->32", (64, 64, 9), (5, 5, 9, 32), N.conv_s2_lax, N.conv_s2_im2col),
    ("alpha conv2 s2 32x32x32->64", (32, 32, 32), (5, 5, 32, 64), N.conv_s2_lax, N.conv_s2_im2col),
    ("alpha conv3 s2 16x16x64->128", (16, 16, 64), (5, 5, 64, 128), N.conv_s2_lax, N.conv_s2_im2col),
    ("alpha conv4 s2 8x8x128->256", (8, 8, 128), (5, 5, 128, 256), N.conv_s2_lax, N.conv_s2_im2col),
    ("alpha conv5+GAP 4x4x256->1024", (4, 4, 256), (5, 5, 256, 1024), N.conv_gap_lax, N.conv_gap_linear),
    ("omega convT1 4x4x256->128", (4, 4, 256), (5, 5, 128, 256), N.conv_transpose_lax, N.conv_transpose_subpixel),
    ("omega convT2 8x8x128->64", (8, 8, 128), (5, 5, 64, 128), N.conv_transpose_lax, N.conv_transpose_subpixel),
    ("omega convT3 16x16x64->32", (16, 16, 64), (5, 5, 32, 64), N.conv_transpose_lax, N.conv_transpose_subpixel),
    ("omega convT4 32x32x32->9", (32, 32, 32), (5, 5, 9, 32), N.conv_transpose_lax, N.conv_transpose_subpixel),
]

MATMUL = {N.conv_transpose_subpixel: N.conv_transpose_subpixel_im2col}  # "matmul" where it differs from "fast"


def bench_layers(batch: int, repeats: int, members: int = 1) -> list[dict]:
    """Each conv layer alone, lax vs fast, forward and forward+backward, timed in interleaved rounds (min).

    ``members`` > 1: also the layer under ``jax.vmap`` over that many members, each with its own kernel (as in a
    population program: XLA sees one grouped convolution for "lax"), against ``members`` solo calls (keys
    ``*_vmap_ms`` and ``*_solo_x_members_ms``, forward+backward)."""
    rows = []
    key = jax.random.PRNGKey(0)
    for name, xs, ws, f_lax, f_fast in LAYERS:
        x = jax.random.normal(key, (batch, *xs))
        w = 0.05 * jax.random.normal(key, ws)
        # grads w.r.t. kernel and input, except for the first layer (the observation needs no gradient)
        argnums = (1,) if "conv1" in name else (0, 1)
        fns, args = {}, {}
        forms = [("lax", f_lax), ("fast", f_fast)]
        if members > 1:  # the matmul formulation (N.members_impl): the fast one but for the transposed convs
            forms.append(("matmul", MATMUL.get(f_fast, f_fast)))
        for tag, f in forms:
            grad = jax.grad(lambda x, w, f=f: jnp.sum(f(x, w) ** 2), argnums=argnums)
            fns[f"{tag}_fwd_ms"] = jax.jit(f)
            fns[f"{tag}_fwdbwd_ms"] = jax.jit(grad)
            if members > 1:  # the same images, each member its own kernel
                fns[f"{tag}_fwdbwd_vmap_ms"] = jax.jit(jax.vmap(grad))
                args[f"{tag}_fwdbwd_vmap_ms"] = (jnp.stack([x] * members),
                                                 jnp.stack([w * (1 + 0.01 * m) for m in range(members)]))
        for k, fn in fns.items():
            jax.block_until_ready(fn(*args.get(k, (x, w))))
        times: dict[str, list[float]] = {k: [] for k in fns}
        for _ in range(repeats):
            for k, fn in fns.items():
                t = time.perf_counter()
                jax.block_until_ready(fn(*args.get(k, (x, w))))
                times[k].append(time.perf_counter() - t)
        row = {"layer": name, "members": members, **{k: 1e3 * min(v) for k, v in times.items()}}
        line = (f"  {name:32s} lax fwd {row['lax_fwd_ms']:8.1f} fwd+bwd {row['lax_fwdbwd_ms']:8.1f} | "
                f"fast fwd {row['fast_fwd_ms']:8.1f} fwd+bwd {row['fast_fwdbwd_ms']:8.1f} ms")
        if members > 1:
            line += f" | M={members} fwd+bwd, vmap vs {members} solo calls:"
            for tag, _ in forms:
                row[f"{tag}_fwdbwd_solo_x_members_ms"] = members * row[f"{tag}_fwdbwd_ms"]
                line += (f" {tag} {row[f'{tag}_fwdbwd_vmap_ms']:.1f} vs "
                         f"{row[f'{tag}_fwdbwd_solo_x_members_ms']:.1f}")
        print(line, flush=True)
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--n-stack", type=int, default=3)
    ap.add_argument("--state-dim", type=int, default=20)
    ap.add_argument("--action-dim", type=int, default=6)
    ap.add_argument("--impls", nargs="+", default=["lax", "fast", "auto"], choices=["lax", "fast", "auto"])
    ap.add_argument("--repeats", type=int, default=8, help="timed calls per formulation (the min is printed)")
    ap.add_argument("--lax-repeats", type=int, default=2, help="timed calls for impl=lax on CPU (slow there)")
    ap.add_argument("--layers", action="store_true", help="also time each conv layer alone")
    ap.add_argument("--layer-repeats", type=int, default=3, help="timed rounds per layer")
    ap.add_argument("--members", type=int, default=1,
                    help="--layers: also time each layer vmapped over this many members (a population's program)")
    ap.add_argument("--skip-steps", action="store_true", help="time the layers only (with --layers)")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args()

    backend = jax.default_backend()
    print(f"backend {backend} ({jax.devices()[0].device_kind}), jax {jax.__version__}, {platform.processor() or ''}")
    print("auto ->", {layer: N.resolve_impl("auto", layer, args.batch) for layer in N.AUTO_CPU})
    out = {"backend": backend, "jax": jax.__version__, "batch": args.batch, "n_stack": args.n_stack, "steps": {}}
    res = {} if args.skip_steps else bench_steps(args.impls, args.batch, args.n_stack, args.state_dim,
                                                 args.action_dim, args.repeats, args.lax_repeats)
    for impl, r in res.items():
        print(f"phi+omega Adam step impl={impl:5s} {r['ms_per_step']:9.1f} ms/step (min of {len(r['ms_all'])}: "
              f"{r['ms_all']}; compile+first {r['compile_and_first_s']:.1f} s)", flush=True)
    out["steps"] = res
    if args.layers:
        out["layers"] = bench_layers(args.batch, args.layer_repeats, args.members)
    if args.json:
        write_json(args.json, out)


if __name__ == "__main__":
    main()
