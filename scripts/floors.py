"""Floors: the arithmetic and memory work of one XSRL training step and of one env step, per agent, and the card's
measured matmul and copy ceilings, hence the fastest either could possibly run (METHOD: count the floor first).

    python scripts/floors.py --json docs/bench/floors_cpu.json                   # counts (any machine)
    python scripts/floors.py --ceilings --json runs/bench/floors_gpu.json       # + measured ceilings (GPU)

Counts:
- ``analytic``: multiply-adds of the networks' layers from their shapes (2 FLOPs each; forward, and backward as
  2x forward: data and weight gradients), the original's formulation (conv5 as a 5x5 conv before the pool);
- ``xla``: XLA's own cost analysis of the compiled programs (FLOPs and bytes accessed, after fusion, on this
  backend): the (phi, omega) Adam step, the whole XSRL training step, the env step and physics alone, at B agents.
Ceilings (``--ceilings``): the best of a few large float32 / TF32 / bf16 matmuls, and a large device copy.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from xsrl_jax.algos import xsrl
from xsrl_jax.algos import xsrl_epoch

from benchutil import write_json


def conv_macs(h, w, cin, cout, k, stride):
    ho, wo = h // stride, w // stride
    return ho * wo * cin * cout * k * k, (ho, wo)


def analytic_network_flops(n_stack: int, state_dim: int = 20, action_dim: int = 6) -> dict:
    """Forward multiply-adds of alpha, beta, gamma, omega (spec 3.2 shapes) -> FLOPs, per agent."""
    macs, h, c = {}, 64, 3 * n_stack
    for i, cout in enumerate((32, 64, 128, 256)):  # alpha: 5x5 stride-2 convs
        m, (h, _) = conv_macs(h, h, c, cout, 5, 2)
        macs[f"alpha_conv{i + 1}"], c = m, cout
    macs["alpha_conv5"] = conv_macs(h, h, c, 1024, 5, 1)[0]
    macs["alpha_head"] = 1024 * 256 + 256 * 32 + 32 * 30
    dims = [state_dim + action_dim, 128, 256, 32, state_dim + action_dim]
    macs["beta"] = sum(a * b for a, b in zip(dims, dims[1:]))
    dims = [30 + state_dim + action_dim, 128, 512, 128, state_dim]
    macs["gamma"] = sum(a * b for a, b in zip(dims, dims[1:]))
    macs["omega_fc"] = state_dim * 32 + 32 * 256 + 256 * 1024 + 1024 * 4096
    h, c = 4, 256
    for i, cout in enumerate((128, 64, 32, 3 * n_stack)):  # omega: 5x5 stride-2 transposed convs, 4 -> 64 px
        macs[f"omega_convt{i + 1}"] = h * h * c * cout * 25  # every input pixel meets 25 output taps
        h, c = 2 * h, cout
    fwd = 2 * sum(macs.values())
    return {"forward_flops": fwd, "forward_backward_flops": 3 * fwd, "layers_macs": macs,
            "conv5_share": macs["alpha_conv5"] / sum(macs.values())}


def xla_cost(fn, *args) -> dict:
    c = jax.jit(fn).lower(*args).compile().cost_analysis()
    c = c[0] if isinstance(c, (list, tuple)) else c
    return {"flops": float(c.get("flops", np.nan)), "bytes": float(c.get("bytes accessed", np.nan))}


def counts(name: str, batch: int) -> dict:
    venv = envs_mjx.make(name, num_envs=batch, check_actions=False)
    cfg = xsrl.XSRLConfig(num_envs=batch, pi_batch_size=max(128, batch // 2) if batch >= 2 else 2)
    spec = xsrl.Spec(n_stack=venv.config.n_stack, action_dim=venv.action_size)
    carry = jax.jit(lambda k: xsrl_epoch.init_carry(venv, cfg, spec, k))(jax.random.PRNGKey(0))
    nets = xsrl.make_nets(cfg, spec)
    o = xsrl.pixels_to_input(carry.env_state.obs["pixels"])
    a = jnp.zeros((batch, venv.action_size))
    out = {"srl_update": xla_cost(lambda st: xsrl.srl_update(nets, cfg, spec.n_stack, st, o, carry.s, a, o)[1],
                                  carry.xsrl),
           "train_step": xla_cost(xsrl_epoch.make_step(venv, cfg, spec), carry),
           "env_step": xla_cost(venv.step, carry.env_state, a)}
    if name != "maze":
        env = venv.env

        def physics(state):
            d = jax.vmap(lambda dd: env.physics_step(dd, jnp.zeros(env.action_size))[0])(state.pipeline_state)
            return d.qpos

        out["physics_step_x1"] = xla_cost(physics, carry.env_state)  # one of the action_repeat physics steps
    per_agent = {k: {kk: v / batch for kk, v in d.items()} for k, d in out.items()}
    return {"batch": batch, "total": out, "per_agent": per_agent,
            "analytic_networks": analytic_network_flops(spec.n_stack, cfg.state_dim, venv.action_size)}


def _best(fn, *args, repeats=5):
    fn(*args).block_until_ready()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn(*args).block_until_ready()
        ts.append(time.perf_counter() - t)
    return min(ts)


def ceilings(n: int = 8192) -> dict:
    out = {}
    for label, dtype, prec in (("f32", jnp.float32, jax.lax.Precision.HIGHEST),
                               ("tf32", jnp.float32, jax.lax.Precision.DEFAULT),
                               ("bf16", jnp.bfloat16, jax.lax.Precision.DEFAULT)):
        x = jnp.ones((n, n), dtype)
        f = jax.jit(lambda a, b, p=prec: jnp.matmul(a, b, precision=p))
        out[f"matmul_{label}_tflops"] = 2 * n**3 / _best(f, x, x) / 1e12
    big = jnp.ones((1 << 28,), jnp.float32)  # 1 GiB
    out["copy_gb_per_s"] = 2 * big.nbytes / _best(jax.jit(lambda v: v * 1.0000001), big) / 1e9
    return out


def main() -> None:
    from envs_mjx import xla_flags

    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="*", default=envs_mjx.names(), choices=envs_mjx.names())
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--ceilings", action="store_true")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    dev = jax.devices()[0]
    report = {"meta": {"device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}", "jax": jax.__version__,
                       "python": platform.python_version()}, "envs": {}}
    def write():  # after every part: a run cut by a time limit keeps what it measured
        if args.json:
            write_json(args.json, report)

    if args.ceilings:
        report["ceilings"] = ceilings()
        print(json.dumps(report["ceilings"]), flush=True)
        write()
    for name in args.envs:
        r = counts(name, args.batch)
        report["envs"][name] = r
        pa = r["per_agent"]
        line = {k: f"{v['flops'] / 1e6:.1f} MFLOP {v['bytes'] / 1e6:.2f} MB" for k, v in pa.items()}
        print(name, f"analytic fwd+bwd {r['analytic_networks']['forward_backward_flops'] / 1e6:.1f} MFLOP/agent",
              json.dumps(line), flush=True)
        if "ceilings" in report:
            c = report["ceilings"]
            fl = {k: max(v["flops"] / (c["matmul_tf32_tflops"] * 1e12), v["bytes"] / (c["copy_gb_per_s"] * 1e9))
                  for k, v in r["total"].items()}
            r["floor_s_at_B"] = fl
            print(name, "floor (s) at B:", json.dumps({k: f"{v * 1e3:.3f} ms" for k, v in fl.items()}))
        write()


if __name__ == "__main__":
    main()
