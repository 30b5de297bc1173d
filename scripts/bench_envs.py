"""Speed of the MJX pixel environments: full env step, physics alone, renderer alone.

    python scripts/bench_envs.py --batch 1 8 32 128 --json runs/bench_envs_cpu.json     # CPU
    python scripts/bench_envs.py --batch 1 32 256 1024 4096 --json runs/bench/bench_envs.json   # GPU

Rates (all after compilation, median of ``--repeats`` timed calls, each a jitted ``lax.scan`` of ``--steps``
decisions so that Python dispatch is not measured):
- ``env``: agent-steps/s of ``VecEnv.step`` (4 physics steps + 3 rendered 96x96 frames + cubic resize to 64x64 +
  observations and auto-reset), actions checking off as in training, in ``--mode`` (default srl, the pretraining
  setting; ``--mode task``: random initial states, as in the SAC transfer);
- ``physics``: agent-steps/s of the same 4 physics steps alone (what an env without pixels costs);
- ``render64`` / ``render96``: images/s of the renderer alone at 64x64 and 96x96 on B states of a rollout.
"""

from __future__ import annotations

import argparse
import json
import platform

import jax

import envs_mjx
from benchutil import timed, write_json
from envs_mjx import render as rnd
from envs_mjx.maze import Maze


def bench_env(name: str, batch: int, steps: int, repeats: int, parts=("env", "physics", "render"),
              winners=("auto",), mode: str = "srl") -> dict[str, float]:
    venv = envs_mjx.make(name, mode=mode, num_envs=batch, check_actions=False)
    env = venv.env
    state = jax.jit(venv.reset)(jax.random.PRNGKey(0))
    actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, batch, env.action_size), minval=-1, maxval=1)

    @jax.jit
    def env_rollout(state, actions):
        return jax.lax.scan(lambda s, a: (venv.step(s, a), None), state, actions)[0]

    def decision_physics(data, a):
        for _ in range(env.config.action_repeat):
            data = env.physics_step(data, a)[0]  # the new data (the reward terms are unused)
        return data

    @jax.jit
    def physics_rollout(data, actions):
        return jax.lax.scan(lambda d, a: (jax.vmap(decision_physics)(d, a), None), data, actions)[0]

    kinematic = isinstance(env, Maze)  # the maze has no physics: env step and renderer only
    out = {}
    if "env" in parts:
        out["env"] = batch * steps / timed(env_rollout, state, actions, repeats=repeats)
    if "physics" in parts and not kinematic:
        out["physics"] = batch * steps / timed(physics_rollout, state.pipeline_state, actions, repeats=repeats)
    if "render" not in parts:
        return out
    # renderer alone, on the states of a short rollout of the physics
    data = state.pipeline_state if kinematic else physics_rollout(state.pipeline_state, actions[: min(steps, 4)])
    for winner in winners:
        for size in (64, 96):
            rays = rnd.camera_rays(size, size, env.config.fovy)

            @jax.jit
            def render_batch(data, rays=rays, winner=winner):
                def one(d):
                    pos, mat = env.camera(d)
                    if kinematic:
                        return rnd.render(env.scene, rays, env._geom_xpos, env._geom_xmat, pos, mat, winner=winner,
                                          rgb=env.geom_rgb(d))[0]
                    return rnd.render(env.scene, rays, d.geom_xpos, d.geom_xmat, pos, mat, winner=winner)[0]

                return jax.vmap(one)(data)

            tag = "" if winner == "auto" else f"_{winner}"
            out[f"render{size}{tag}"] = batch / timed(render_batch, data, repeats=repeats)
    return out


def main() -> None:
    from envs_mjx import xla_flags

    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="*", default=envs_mjx.names(), choices=envs_mjx.names())
    p.add_argument("--batch", nargs="*", type=int, default=[1, 8, 32, 128])
    p.add_argument("--steps", type=int, default=10, help="decisions per timed call")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--parts", nargs="*", default=["env", "physics", "render"], choices=["env", "physics", "render"])
    p.add_argument("--winners", nargs="*", default=["auto"], choices=list(rnd.WINNER_METHODS))
    p.add_argument("--mode", default="srl", choices=["srl", "task"],
                   help="srl: XSRL pretraining (fixed start, long episodes); task: random starts, the cheetah's "
                        "fall ends episodes (a reset on most steps once agents fall)")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    dev = jax.devices()[0]
    meta = {"mode": args.mode, "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}", "jax": jax.__version__,
            "mujoco": __import__("mujoco").__version__, "python": platform.python_version(),
            "machine": platform.machine(), "cpus": __import__("os").cpu_count()}
    print(json.dumps(meta))
    rows = []
    for name in args.envs:
        for batch in args.batch:
            r = bench_env(name, batch, args.steps, args.repeats, tuple(args.parts), tuple(args.winners), args.mode)
            if "env" in r and "physics" in r:
                r["env_over_physics"] = r["env"] / r["physics"]
            rows.append({"env": name, "batch": batch, **r})
            print(f"{name:9s} B={batch:<6d} " + "  ".join(f"{k}={v:,.2f}" if k == "env_over_physics" else
                                                          f"{k}={v:,.0f}" for k, v in r.items()), flush=True)
            if args.json:  # after every row: a run cut by a time limit keeps what it measured
                write_json(args.json, {"meta": meta, "rows": rows})


if __name__ == "__main__":
    main()
