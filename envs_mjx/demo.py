"""Environment demo: a short GIF and the initial frame of each MJX env.

    python -m envs_mjx.demo --out runs/demo --steps 60 --num-envs 4

Each env runs ``num_envs`` agents in task mode (random initial states) under a smooth random action sequence; the
GIF shows agent 0's newest frame of every decision (64x64, upscaled 4x) next to the frame the renderer makes at
96x96.
"""

from __future__ import annotations

import argparse
import os
import time

import imageio.v2 as imageio
import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx


def smooth_actions(key: jax.Array, steps: int, num_envs: int, action_size: int) -> jax.Array:
    """Random sinusoids in [-1, 1]: float32[steps, num_envs, action_size]."""
    k1, k2 = jax.random.split(key)
    freq = jax.random.uniform(k1, (num_envs, action_size), minval=0.05, maxval=0.3)
    phase = jax.random.uniform(k2, (num_envs, action_size), maxval=2 * np.pi)
    t = jnp.arange(steps, dtype=jnp.float32)[:, None, None]
    return jnp.sin(2 * np.pi * freq * t + phase)


def run(name: str, out: str, steps: int, num_envs: int, seed: int) -> dict[str, float]:
    env = envs_mjx.make(name, mode="task", num_envs=num_envs)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    full = jax.jit(lambda d: env.env.render_full(jax.tree.map(lambda x: x[0], d))[0])
    key = jax.random.PRNGKey(seed)
    state = reset(key)
    actions = smooth_actions(jax.random.fold_in(key, 1), steps, num_envs, env.action_size)
    up = lambda x: np.kron(np.asarray(x), np.ones((4, 4, 1), np.uint8))  # noqa: E731
    first = np.asarray(state.obs["pixels"][0, -3:]).transpose(1, 2, 0)
    imageio.imwrite(os.path.join(out, f"{name}_init.png"), up(first))
    frames, t0 = [], time.time()
    for t in range(steps):
        state = step(state, actions[t])
        small = np.asarray(state.obs["pixels"][0, -3:]).transpose(1, 2, 0)
        big = np.asarray(full(state.pipeline_state))
        pad = np.full((256, 256 + 384 + 8, 3), 255, np.uint8)
        pad[:, :256] = up(small)
        pad[:, 264:264 + 384] = np.kron(big, np.ones((4, 4, 1), np.uint8))[64:320]
        frames.append(pad)
    jax.block_until_ready(state)
    path = os.path.join(out, f"{name}.gif")
    imageio.mimsave(path, frames, duration=0.066, loop=0)
    return {"seconds": time.time() - t0, "score_agent0": float(state.info["score"][0])}


def main() -> None:
    from envs_mjx import xla_flags

    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--envs", nargs="*", default=envs_mjx.names(), choices=envs_mjx.names())
    args = p.parse_args()
    os.makedirs(args.out, exist_ok=True)
    for name in args.envs:
        r = run(name, args.out, args.steps, args.num_envs, args.seed)
        print(f"{name}: wrote {args.out}/{name}.gif and {name}_init.png ({args.steps} decisions x {args.num_envs} "
              f"agents in {r['seconds']:.1f} s after compilation)")


if __name__ == "__main__":
    main()
