"""XSRL on a host env: the PyBullet maze (``env=maze_bullet``) stepped in numpy, the same jitted updates.

The training step is the one of :func:`xsrl_jax.xsrl.make_step`, cut at the env: the actions come from the jitted
``act``, colliding ones are re-drawn against the env's own bump test (spec 3.1: the original's rejection loop, up to
``max_resample`` rounds), ``envs_bullet.vector.VecMaze`` steps the 32 PyBullet mazes, and the jitted
:func:`xsrl_jax.xsrl.learn` does everything after the env step. Only the env step, the bump test and the loop over
steps run in Python. The carry is the same :class:`xsrl_jax.xsrl.Carry` with the current observations (uint8
pixels) as its ``env_state``; the PyBullet envs' own state (poses, counters, RNGs) is saved beside each checkpoint by
the trainer, so a killed run resumes exactly.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from xsrl_jax import xsrl
from xsrl_jax.checkpoint import template

HOST_ENVS = ("maze_bullet",)
# env options of maze_bullet -> VecMaze / MazeEnv keywords (srl_horizon is the base of the 500..531 stagger)
MAZE_BULLET_OPTIONS = {"distractor": "distractor", "srl_horizon": "horizon", "workers": "workers"}
ACTION_SIZE = 2  # the TurtleBot's wheel velocities


@dataclasses.dataclass(frozen=True)
class HostConfig:
    n_stack: int = 1
    image_size: int = 64
    mode: str = "srl"


class HostEnv:
    """``VecMaze`` with what the trainer asks of an env. ``env`` is the JAX twin with the same options, used only
    for the discovery-policy video (its frames equal PyBullet's, scripts/parity_maze.py)."""

    def __init__(self, num_envs: int, seed: int, options: dict):
        from envs_bullet.vector import VecMaze

        import envs_mjx

        unknown = sorted(set(options) - set(MAZE_BULLET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown option(s) {unknown} for env 'maze_bullet'; valid options: "
                             f"{sorted(MAZE_BULLET_OPTIONS)}")
        kw = {MAZE_BULLET_OPTIONS[k]: v for k, v in options.items()}
        self.vec = VecMaze(num_envs, seed=seed, mode="srl", **kw)
        twin = {k: v for k, v in options.items() if k in ("distractor", "srl_horizon")}
        self.env = envs_mjx.make("maze", check_actions=False, **twin)
        self.num_envs = num_envs
        self.config = HostConfig()
        self.action_size = ACTION_SIZE
        self.testset = testset_of(options)

    def close(self) -> None:
        self.vec.close()


def init_carry(henv: HostEnv, cfg: xsrl.XSRLConfig, spec: xsrl.Spec, key: jax.Array) -> xsrl.Carry:
    """As :func:`xsrl_jax.xsrl.init_carry`, with the PyBullet envs reset (their seeds: run seed + i + 1)."""
    nets = xsrl.make_nets(cfg, spec)
    st, (_, k_s, k_run) = jax.jit(lambda k: xsrl.init_learner(cfg, spec, k))(key)  # the JAX maze's program
    pixels = jnp.asarray(henv.vec.reset()["pixels"])
    s0 = jax.jit(lambda st, o, k: xsrl.reset_state(nets, cfg, st.phi, xsrl.pixels_to_input(o), k,
                                                    spec.action_dim))(st, pixels, k_s)
    return xsrl.Carry(st, pixels, s0, k_run)


def testset_of(options: dict) -> tuple[str, dict]:
    """The test set of a maze_bullet run: the JAX maze's (the twins' frames agree), with the run's distractor."""
    return "maze", {k: v for k, v in options.items() if k == "distractor"}


def carry_template(num_envs: int, cfg: xsrl.XSRLConfig, spec: xsrl.Spec) -> xsrl.Carry:
    """Zeros shaped as :func:`init_carry`'s carry, found by tracing: a restore target that starts no PyBullet env."""
    nets = xsrl.make_nets(cfg, spec)
    pixels = jax.ShapeDtypeStruct((num_envs, 3 * spec.n_stack, spec.image_size, spec.image_size), jnp.uint8)

    def build(key, o):
        st, (_, k_s, k_run) = xsrl.init_learner(cfg, spec, key)
        s0 = xsrl.reset_state(nets, cfg, st.phi, xsrl.pixels_to_input(o), k_s, spec.action_dim)
        return xsrl.Carry(st, o, s0, k_run)

    return template(build, jax.random.PRNGKey(0), pixels)


def make_epoch(henv: HostEnv, cfg: xsrl.XSRLConfig, spec: xsrl.Spec):
    """An epoch of ``epoch_steps`` training steps on the host env, then the reset rule; logs as ``make_epoch``."""
    nets = xsrl.make_nets(cfg, spec)
    A = spec.action_dim
    px = xsrl.pixels_to_input
    split4 = jax.jit(lambda k: jax.random.split(k, 4))
    split2 = jax.jit(lambda k: jax.random.split(k, 2))

    def bumps(a):  # the PyBullet envs' own bump test, from the jitted rejection loop
        return jax.pure_callback(lambda x: henv.vec.bumps(np.asarray(x)),
                                 jax.ShapeDtypeStruct((henv.num_envs,), jnp.bool_), a)

    choose = jax.jit(lambda st, s, k_act, k_res: xsrl.choose_actions(nets, cfg, st, s, k_act, k_res, A, bumps))

    @jax.jit
    def learn(st, s, o_t, a, eps, o_next, o_new, done, k):
        return xsrl.learn(nets, cfg, spec, st, s, px(o_t), a, eps, px(o_next), lambda: px(o_new), done, k)

    end = jax.jit(lambda st, k: xsrl.epoch_end(nets, cfg, st, k))
    visits = jax.jit(lambda xy: xsrl.visit_map(xy, henv.env.visit_extent, cfg.visit_cell))

    def epoch(carry: xsrl.Carry) -> tuple[xsrl.Carry, dict]:
        st, s, pixels, key = carry.xsrl, carry.s, carry.env_state, carry.key
        logs, xys = [], []
        for _ in range(cfg.epoch_steps):
            key, k_act, k_reset, k_res = split4(key)
            a, eps, bump_logs = choose(st, s, k_act, k_res)  # spec 3.1: colliding agents re-drawn
            a = np.asarray(a)
            obs, _, done, info = henv.vec.step(a)
            st, s, step_logs = learn(st, s, pixels, jnp.asarray(a), eps,
                                     info["last_obs"]["pixels"], obs["pixels"], jnp.asarray(done), k_reset)
            pixels = jnp.asarray(obs["pixels"])
            step_logs = {**step_logs, **bump_logs, "explore/end_reached": bool(info["end_reached"].any())}
            xys.append(info["last_obs"]["ground_truth"][:, :2])
            logs.append(step_logs)
        stacked = {k: np.stack([np.asarray(x[k]) for x in logs]) for k in logs[0]}
        key, k = split2(key)
        st, elogs = end(st, k)
        elogs = dict(elogs)
        elogs["visits"] = visits(jnp.asarray(np.stack(xys)))
        return xsrl.Carry(st, pixels, s, key), {"steps": stacked, "epoch": elogs}

    return epoch
