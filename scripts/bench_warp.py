"""Our batched renderer against MJX's Warp ray tracer (``mjx.render``), same card, same poses, one process.

    python scripts/bench_warp.py --envs cheetah pendulum --batch 32 1024 4096 8192 --sizes 64 96 --json runs/bench/warp.json

For each env, B and image size: images/s of
- ``ours``: ``envs_mjx.render.render`` vmapped over B states (the env's camera, RGB + geom-id, float32 shading,
  uint8 out), inside one jit;
- ``warp``: ``mjx.refit_bvh`` + ``mjx.render`` (MuJoCo Warp, ``impl='warp'``) on the same B poses, one camera per
  world at the same resolution, RGB only, textures on, shadows off (its defaults), inside one jit.
The poses are those of a short random-action rollout of the env's physics (our MJX model), put into Warp data
with ``mjx.forward``. Warp needs a CUDA GPU and the ``warp-lang`` package; without them the ``warp`` column is
absent and the script says why (ours still runs, on any backend).
"""

from __future__ import annotations

import argparse
import platform

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

import envs_mjx
from benchutil import timed, write_json
from envs_mjx import render as rnd


def warp_available() -> tuple[bool, str]:
    """(usable, reason): Warp installed and a CUDA device present."""
    try:
        import mujoco.mjx.warp as mjxw
    except Exception as e:  # noqa: BLE001 - any import failure means "not available", said in the output
        return False, f"mujoco.mjx.warp import failed: {e}"
    if not mjxw.WARP_INSTALLED:
        return False, "warp-lang is not installed"
    if jax.default_backend() != "gpu":
        return False, f"Warp renders on CUDA only; the JAX backend is {jax.default_backend()}"
    return True, ""


def rollout(name: str, batch: int, steps: int = 4):
    """(env, mjx.Data[B]) after a few random-action decisions from the env's reset states."""
    venv = envs_mjx.make(name, num_envs=batch, check_actions=False)
    env = venv.env
    state = jax.jit(venv.reset)(jax.random.PRNGKey(0))
    acts = jax.random.uniform(jax.random.PRNGKey(1), (steps, batch, env.action_size), minval=-1, maxval=1)

    @jax.jit
    def physics(data, acts):
        def decision(d, a):
            for _ in range(env.config.action_repeat):
                d = env.physics_step(d, a)[0]
            return d

        return jax.lax.scan(lambda d, a: (jax.vmap(decision)(d, a), None), data, acts)[0]

    return env, physics(state.pipeline_state, acts)


def bench_ours(env, data, size: int, repeats: int) -> float:
    rays = rnd.camera_rays(size, size, env.config.fovy)

    @jax.jit
    def render_batch(data):
        def one(d):
            pos, mat = env.camera(d)
            return rnd.render(env.scene, rays, d.geom_xpos, d.geom_xmat, pos, mat)[0]

        return jax.vmap(one)(data)

    return data.qpos.shape[0] / timed(render_batch, data, repeats=repeats)


def bench_warp(env, qpos: jax.Array, size: int, repeats: int) -> float:
    mj: mujoco.MjModel = env.mj_model
    batch = qpos.shape[0]
    mx = mjx.put_model(mj, impl="warp")
    dx = jax.vmap(lambda _: mjx.make_data(mj, impl="warp"))(jnp.arange(batch))
    dx = dx.replace(qpos=qpos)
    dx = jax.jit(jax.vmap(mjx.forward, in_axes=(None, 0)))(mx, dx)
    rc = mjx.create_render_context(mjm=mj, nworld=batch, cam_res=(size, size), render_rgb=True, render_depth=False,
                                   use_textures=True, use_shadows=False)
    ctx = rc.pytree()

    @jax.jit
    def render_batch(dx):
        dx = mjx.refit_bvh(mx, dx, ctx)
        rgb, _, dx = mjx.render(mx, dx, ctx)
        return rgb

    return batch / timed(render_batch, dx, repeats=repeats)


def main() -> None:
    from envs_mjx import xla_flags

    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="*", default=["cheetah", "pendulum"], choices=["cheetah", "pendulum"])
    p.add_argument("--batch", nargs="*", type=int, default=[32, 1024, 4096, 8192])
    p.add_argument("--sizes", nargs="*", type=int, default=[64, 96])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", default=None)
    args = p.parse_args()

    ok, why = warp_available()
    if not ok:
        print(f"warp column skipped: {why}")
    rows = []
    for name in args.envs:
        for batch in args.batch:
            env, data = rollout(name, batch)
            for size in args.sizes:
                row = {"env": name, "batch": batch, "size": size}
                row["ours"] = bench_ours(env, data, size, args.repeats)
                if ok:
                    try:
                        row["warp"] = bench_warp(env, data.qpos, size, args.repeats)
                    except Exception as e:  # noqa: BLE001 - one failing row must not lose the others
                        row["warp_error"] = f"{type(e).__name__}: {e}"[:500]
                rows.append(row)
                w = row.get("warp")
                print(f"{name:9s} B={batch:5d} {size}x{size}: ours {row['ours']:12,.0f} img/s   warp "
                      + (f"{w:12,.0f} img/s   ours/warp {row['ours'] / w:5.2f}" if w else row.get("warp_error", "-")),
                      flush=True)
                if args.json:
                    _write(args.json, rows, why)
    if args.json:
        _write(args.json, rows, why)


def _write(path: str, rows: list, why: str) -> None:
    meta = {"backend": jax.default_backend(), "device": str(jax.devices()[0].device_kind), "jax": jax.__version__,
            "mujoco": mujoco.__version__, "python": platform.python_version(), "warp_skipped": why}
    try:
        import warp
        meta["warp"] = warp.config.version
    except Exception:  # noqa: BLE001
        pass
    write_json(path, {"meta": meta, "rows": rows})


if __name__ == "__main__":
    main()
