"""XSRL on a host env (``envs_bullet.adapter``, e.g. a PyBullet env) stepped in numpy, the same jitted updates.

The training step is the one of :func:`xsrl_jax.algos.xsrl_epoch.make_step`, cut at the env: the actions come from the
jitted ``act``, colliding ones are re-drawn against the env's declared bump test (spec 3.1: the original's rejection
loop, up to ``max_resample`` rounds), the host env's ``vec`` steps its agents, and the jitted
:func:`xsrl_jax.algos.xsrl_epoch.learn` does everything after the env step. Only the env step, the bump test and the
loop over steps run in Python. The carry is the same :class:`xsrl_jax.algos.xsrl_epoch.Carry` with the current
observations (uint8 pixels) as its ``env_state``; the PyBullet envs' own state (poses, counters, RNGs) is saved beside
each checkpoint by the trainer, so a killed run resumes exactly.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from envs_bullet import adapter
from xsrl_jax.eval import testsets
from xsrl_jax.algos import xsrl
from xsrl_jax.algos import xsrl_epoch
from xsrl_jax.training.checkpoint import CheckpointError, template

HOST_ENVS = adapter.HOST_ENVS
HostConfig = adapter.HostConfig
HostEnv = adapter.HostEnv
ACTION_SIZE = adapter.action_size(HOST_ENVS[0])  # the one host env's (a restore template needs no env)


def make(name: str, num_envs: int, seed: int, options: dict) -> HostEnv:
    """Host env ``name`` (``envs_bullet.adapter``) with ``num_envs`` agents, agent i seeded ``seed + i + 1``."""
    return adapter.make(name, num_envs, seed, options)


def init_carry(henv: HostEnv, cfg: xsrl.XSRLConfig, spec: xsrl.Spec, key: jax.Array) -> xsrl_epoch.Carry:
    """As :func:`xsrl_jax.algos.xsrl_epoch.init_carry`, with the PyBullet envs reset (their seeds: run seed + i + 1)."""
    nets = xsrl.make_nets(cfg, spec)
    st, (_, k_s, k_run) = jax.jit(lambda k: xsrl_epoch.init_learner(cfg, spec, k))(key)  # the JAX envs' program
    pixels = jnp.asarray(henv.vec.reset()["pixels"])
    s0 = jax.jit(lambda st, o, k: xsrl.reset_state(nets, cfg, st.phi, xsrl.pixels_to_input(o), k,
                                                    spec.action_dim))(st, pixels, k_s)
    return xsrl_epoch.Carry(st, pixels, s0, k_run)


def testset_of(options: dict, name: str = HOST_ENVS[0]) -> tuple[str, dict]:
    """The (JAX env, options) whose test set evaluates a run of host env ``name``."""
    return adapter.testset_of(name, options)


def carry_template(num_envs: int, cfg: xsrl.XSRLConfig, spec: xsrl.Spec) -> xsrl_epoch.Carry:
    """Zeros shaped as :func:`init_carry`'s carry, found by tracing: a restore target that starts no PyBullet env."""
    nets = xsrl.make_nets(cfg, spec)
    pixels = jax.ShapeDtypeStruct((num_envs, 3 * spec.n_stack, spec.image_size, spec.image_size), jnp.uint8)

    def build(key, o):
        st, (_, k_s, k_run) = xsrl_epoch.init_learner(cfg, spec, key)
        s0 = xsrl.reset_state(nets, cfg, st.phi, xsrl.pixels_to_input(o), k_s, spec.action_dim)
        return xsrl_epoch.Carry(st, o, s0, k_run)

    return template(build, jax.random.PRNGKey(0), pixels)


def make_epoch(henv: HostEnv, cfg: xsrl.XSRLConfig, spec: xsrl.Spec):
    """An epoch of ``epoch_steps`` training steps on the host env, then the reset rule; logs as ``make_epoch``."""
    nets = xsrl.make_nets(cfg, spec)
    A = spec.action_dim
    px = xsrl.pixels_to_input
    split4 = jax.jit(lambda k: jax.random.split(k, 4))
    split2 = jax.jit(lambda k: jax.random.split(k, 2))

    def bumps(a):  # the PyBullet envs' own bump test, from the jitted rejection loop
        return jax.pure_callback(lambda x: henv.offers.bump(None, np.asarray(x)),
                                 jax.ShapeDtypeStruct((henv.num_envs,), jnp.bool_), a)

    choose = jax.jit(lambda st, s, k_act, k_res: xsrl_epoch.choose_actions(nets, cfg, st, s, k_act, k_res, A, bumps))

    @jax.jit
    def learn(st, s, o_t, a, eps, o_next, o_new, done, k):
        return xsrl_epoch.learn(nets, cfg, spec, st, s, px(o_t), a, eps, px(o_next), lambda: px(o_new), done, k)

    end = jax.jit(lambda st, k: xsrl.epoch_end(nets, cfg, st, k))
    explore = henv.offers.exploration
    visits = jax.jit(lambda xy: xsrl_epoch.visit_map(xy, explore.extent, cfg.visit_cell))

    def epoch(carry: xsrl_epoch.Carry) -> tuple[xsrl_epoch.Carry, dict]:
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
            stats = explore.stats(info)
            step_logs = {**step_logs, **bump_logs, "explore/end_reached": bool(stats["end_reached"].any())}
            xys.append(stats["xy"])
            logs.append(step_logs)
        stacked = {k: np.stack([np.asarray(x[k]) for x in logs]) for k in logs[0]}
        key, k = split2(key)
        st, elogs = end(st, k)
        elogs = dict(elogs)
        elogs["visits"] = visits(jnp.asarray(np.stack(xys)))
        return xsrl_epoch.Carry(st, pixels, s, key), {"steps": stacked, "epoch": elogs}

    return epoch


@dataclasses.dataclass(frozen=True)
class HostPrograms:
    """A host env's run as the trainer sees every env's (``xsrl_jax.training.train_xsrl.Programs``): ``init(key)``,
    ``template(key)`` (a restore target that starts no PyBullet env), ``epoch(carry)``, ``error(phi, omega, testset
    arrays)``, ``testset`` (the JAX test set that evaluates it), ``max_devices`` (1), ``meta()`` (the PyBullet envs'
    own state, saved beside each checkpoint), ``restored(carry, meta, run_dir)`` (their state set back, checked
    against the saved observations) and ``close()``."""

    venv: HostEnv
    init: Callable
    template: Callable
    epoch: Callable
    error: Callable
    testset: tuple[str, dict]
    name: str
    max_devices: int = 1

    def meta(self) -> dict:
        return {"env_state": self.venv.vec.get_state()}

    def restored(self, carry: xsrl_epoch.Carry, meta: dict, run_dir: str) -> None:
        if "env_state" not in meta:
            raise CheckpointError(f"checkpoint in {run_dir} has no host env state: cannot resume {self.name}")
        obs = self.venv.vec.set_state(meta["env_state"])
        if not np.array_equal(obs["pixels"], np.asarray(carry.env_state)):
            raise CheckpointError(f"the PyBullet env state saved in {run_dir} does not reproduce the saved "
                                  f"observations: refusing to resume")

    def close(self) -> None:
        self.venv.close()


def programs(env_cfg: dict, cfg: xsrl.XSRLConfig, seed: int) -> HostPrograms:
    """The host env of ``env_cfg`` (agent i seeded ``seed + i + 1``) and its run's programs."""
    henv = make(env_cfg["name"], cfg.num_envs, seed, dict(env_cfg.get("options") or {}))
    spec = xsrl.Spec(n_stack=henv.config.n_stack, action_dim=henv.action_size, image_size=henv.config.image_size)
    nets = xsrl.make_nets(cfg, spec)
    return HostPrograms(
        venv=henv, init=lambda key: init_carry(henv, cfg, spec, key),
        template=lambda key: carry_template(cfg.num_envs, cfg, spec), epoch=make_epoch(henv, cfg, spec),
        error=jax.jit(lambda phi, omega, ts: testsets.next_frame_error(nets, phi, omega, ts, spec.n_stack)),
        testset=henv.testset, name=env_cfg["name"])
