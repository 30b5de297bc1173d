"""XSRL's training step and epoch (spec 3, 4): the env step, the updates of :mod:`xsrl_jax.algos.xsrl` after it
(:func:`learn`, the part a host-stepped env shares), and :func:`make_epoch`, one ``lax.scan`` over an epoch's steps.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from xsrl_jax.algos.xsrl import (Nets, Spec, XSRLConfig, XSRLState, act, epoch_end, init, make_nets, pixels_to_input,
                                 policy_update, reset_state, sample_intrinsic, srl_update)


# ------------------------------------------------------------------------------------------------ the epoch scan
@struct.dataclass
class Carry:
    """Everything an epoch carries: learner state, env state, recurrent states s_t, key."""

    xsrl: XSRLState
    env_state: Any
    s: jax.Array  # [B, S]
    key: jax.Array


def learn(nets: Nets, cfg: XSRLConfig, spec: Spec, st: XSRLState, s: jax.Array, o_t: jax.Array, a: jax.Array,
          eps: jax.Array, o_next: jax.Array, o_new: Callable[[], jax.Array], done: jax.Array, key: jax.Array):
    """Everything of a training step after the env step (the part a host-stepped env shares).

    o_t, o_next: float32[B, H, W, C] (o_{t+1} before any reset); ``o_new()`` gives the observations after the
    resets (only called on steps where some agent is ``done: bool[B]``). Returns (state, s_{t+1}, logs)."""
    A = spec.action_dim
    st, loss, s_next = srl_update(nets, cfg, spec.n_stack, st, o_t, s, a, o_next)
    st = st.replace(step=st.step + 1)
    logs = {"loss_next_obs": loss}
    if cfg.uses_policy:
        st = jax.lax.cond(st.step % cfg.pi_sampling == 0,
                          lambda x: sample_intrinsic(nets, cfg, x, o_t, s, s_next, a, eps),
                          lambda x: x, st)

        def upd(x):
            return policy_update(nets, cfg, x, A)

        dummy = jax.eval_shape(upd, st)[1]
        st, ulogs = jax.lax.cond(st.step % cfg.pi_update == 0, upd,
                                 lambda x: (x, jax.tree.map(lambda d: jnp.zeros(d.shape, d.dtype), dummy)), st)
        logs.update({f"pi/{k}": v for k, v in ulogs.items()})
        logs["pi/updated"] = st.step % cfg.pi_update == 0

    def reset_done():  # only on steps where some agent finished: s <- phi(o_0, eps, 0) for those agents
        return jnp.where(done[:, None], reset_state(nets, cfg, st.phi, o_new(), key, A), s_next)

    s_new = jax.lax.cond(jnp.any(done), reset_done, lambda: s_next)
    logs["done"] = done.sum()
    return st, s_new, logs


def make_step(env, cfg: XSRLConfig, spec: Spec) -> Callable[[Carry], tuple[Carry, dict]]:
    """One training step: act, env step, phi/omega update, sampling/updates on their schedules, state resets."""
    nets = make_nets(cfg, spec)
    A = spec.action_dim

    def step(carry: Carry) -> tuple[Carry, dict]:
        key, k_act, k_reset, k_res = jax.random.split(carry.key, 4)
        st = carry.xsrl
        o_t = pixels_to_input(carry.env_state.obs["pixels"])
        bumps = None
        if env.offers.bump is not None:  # spec 3.1: agents never bump during XSRL training
            bumps = lambda aa: env.offers.bump(carry.env_state, aa)  # noqa: E731
        a, eps, logs = choose_actions(nets, cfg, st, carry.s, k_act, k_res, A, bumps)
        env_state = env.step(carry.env_state, a)
        o_next = pixels_to_input(env_state.info["last_obs"]["pixels"])  # o_{t+1}, before any auto-reset
        if env.offers.exploration is not None:  # where the agents are, whether one reached the far end (Figure 6)
            stats = env.offers.exploration.stats(env_state)
            logs["explore/xy"] = stats["xy"]
            logs["explore/end_reached"] = jnp.any(stats["end_reached"])
        st, s_new, llogs = learn(nets, cfg, spec, st, carry.s, o_t, a, eps, o_next,
                                 lambda: pixels_to_input(env_state.obs["pixels"]), env_state.done > 0, k_reset)
        logs.update(llogs)
        return Carry(st, env_state, s_new, key), logs

    return step


def choose_actions(nets: Nets, cfg: XSRLConfig, st: XSRLState, s: jax.Array, k_act: jax.Array, k_res: jax.Array,
                   action_dim: int, bumps: Callable | None = None) -> tuple[jax.Array, jax.Array, dict]:
    """The agents' actions (:func:`act`); with an env's bump test ``bumps(a) -> bool[B]``, those of colliding agents
    re-drawn (:func:`resample_bumps`). Returns (a, eps, logs)."""
    a, eps = act(nets, cfg, st, s, k_act, action_dim)
    if bumps is None:
        return a, eps, {}
    a, eps, tries, left = resample_bumps(bumps, lambda k: act(nets, cfg, st, s, k, action_dim), a, eps, k_res,
                                         cfg.max_resample)
    return a, eps, {"bump/resample_rounds": tries, "bump/unresolved": left}


def resample_bumps(bumps: Callable, draw: Callable, a: jax.Array, eps: jax.Array, key: jax.Array, max_tries: int):
    """Re-draws the actions of the agents whose move would collide until none does (the original's rejection loop,
    spec 3.1, up to ``max_tries`` rounds). ``bumps(a) -> bool[B]``; ``draw(key) -> (a, eps)`` for all agents.

    Returns (a, eps, rounds, agents still colliding)."""
    def cond(c):
        return jnp.any(c[2]) & (c[4] < max_tries)

    def body(c):
        a, eps, bad, key, i = c
        key, k = jax.random.split(key)
        a2, e2 = draw(k)
        a = jnp.where(bad[:, None], a2, a)
        eps = jnp.where(bad[:, None], e2, eps)
        return a, eps, bad & bumps(a), key, i + 1

    a, eps, bad, _, rounds = jax.lax.while_loop(cond, body, (a, eps, bumps(a), key, jnp.int32(0)))
    return a, eps, rounds, bad.sum()


def visit_map(xy: jax.Array, extent, cell: float) -> jax.Array:
    """Counts of positions ``xy: [..., 2]`` in cells of ``cell`` metres over ``extent = ((x0, x1), (y0, y1))``.
    Returns int32[ny, nx] (row = y)."""
    (x0, x1), (y0, y1) = extent
    nx, ny = int(round((x1 - x0) / cell)), int(round((y1 - y0) / cell))
    p = xy.reshape(-1, 2)
    ix = jnp.clip(jnp.floor((p[:, 0] - x0) / cell).astype(jnp.int32), 0, nx - 1)
    iy = jnp.clip(jnp.floor((p[:, 1] - y0) / cell).astype(jnp.int32), 0, ny - 1)
    return jnp.zeros(ny * nx, jnp.int32).at[iy * nx + ix].add(1).reshape(ny, nx)


def make_epoch(env, cfg: XSRLConfig, spec: Spec) -> Callable[[Carry], tuple[Carry, dict]]:
    """A whole epoch (``epoch_steps`` training steps, then the reset rule) as one jittable function."""
    step = make_step(env, cfg, spec)
    nets = make_nets(cfg, spec)

    def epoch(carry: Carry) -> tuple[Carry, dict]:
        carry, logs = jax.lax.scan(lambda c, _: step(c), carry, None, length=cfg.epoch_steps)
        key, k = jax.random.split(carry.key)
        st, elogs = epoch_end(nets, cfg, carry.xsrl, k)
        if "explore/xy" in logs:  # [steps, B, 2] -> a visit count map, the only thing that leaves the device
            elogs["visits"] = visit_map(logs.pop("explore/xy"), env.offers.exploration.extent, cfg.visit_cell)
        return carry.replace(xsrl=st, key=key), {"steps": logs, "epoch": elogs}

    return epoch


def init_carry(env, cfg: XSRLConfig, spec: Spec, key: jax.Array) -> Carry:
    """Learner state, env reset and s_0 of every agent: ``start_carry(env, cfg, spec, *init_learner(cfg, spec,
    key))``, in two parts so that they can be compiled apart (see :func:`init_learner`)."""
    return start_carry(env, cfg, spec, *init_learner(cfg, spec, key))


def init_learner(cfg: XSRLConfig, spec: Spec, key: jax.Array) -> tuple[XSRLState, jax.Array]:
    """The learner state of a run seeded with ``key`` and the three keys its :func:`start_carry` takes.

    It depends on the networks (``spec``, state and layer sizes) but not on the env, the batch or the schedules, so
    one compiled program serves every such config (the persistent compilation cache finds it: on a CPU it is ~20 s of
    compilation, one threefry program per parameter tensor)."""
    keys = jax.random.split(key, 4)
    return init(cfg, spec, keys[0]), keys[1:]


def start_carry(env, cfg: XSRLConfig, spec: Spec, st: XSRLState, keys: jax.Array) -> Carry:
    """The env reset and s_0 = phi(o_0, eps, 0) of every agent around the learner state ``st``; ``keys``: the
    ``[3, 2]`` keys of :func:`init_learner` (env reset, state noise, the run's key)."""
    nets = make_nets(cfg, spec)
    k_env, k_s, k_run = keys[0], keys[1], keys[2]
    env_state = env.reset(k_env)
    s0 = reset_state(nets, cfg, st.phi, pixels_to_input(env_state.obs["pixels"]), k_s, spec.action_dim)
    return Carry(st, env_state, s0, k_run)
