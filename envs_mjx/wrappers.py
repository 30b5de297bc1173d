"""Batched stepping with automatic resets and the original's staggered horizons."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from envs_mjx.base import Offers, PixelEnv


def staggered_horizons(horizon: int, stagger: int, num_envs: int) -> np.ndarray:
    """spec 3.1: ``linspace(h, h + 31, 32).astype(int)`` = 500, 501, ..., 531 for 32 agents ("to remove
    correlations"); the same rule for any number of agents."""
    return np.linspace(horizon, horizon + stagger, num_envs).astype(np.int32)


def _tree_where(mask: jax.Array, a, b):
    def sel(x, y):
        m = mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))
        return jnp.where(m, x, y)

    return jax.tree.map(sel, a, b)


class VecEnv:
    """``num_envs`` agents of one env stepped together (the first axis of every leaf of the state).

    ``step`` runs the agents' decisions vmapped, then resets the finished ones; the reset work (initial state and
    its render) is skipped entirely on the steps where no agent is done, and with a fixed start (srl mode) it is
    one init and one render for the whole batch. In srl mode agent i gets the horizon
    ``staggered_horizons(...)[i]`` for all its episodes. Only the env's public methods are used (``step_once``,
    ``reset_done``, ``fresh_state``, ``check_action``, ``reset``).

    ``offers`` is the env's :class:`envs_mjx.base.Offers` with its state functions batched: ``bump(state, a)`` gives
    bool[num_envs], ``exploration.stats(state)`` per-agent arrays.
    """

    def __init__(self, env: PixelEnv, num_envs: int):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.env = env
        self.num_envs = num_envs
        cfg = env.config
        stagger = cfg.srl_stagger if cfg.mode == "srl" else 0
        self.horizons = staggered_horizons(cfg.horizon, stagger, num_envs)

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def observation_size(self):
        return self.env.observation_size

    @property
    def config(self):
        return self.env.config

    def reset(self, rng: jax.Array) -> State:
        """rng: one PRNG key; returns the batched state (leading axis num_envs)."""
        state = jax.vmap(self.env.reset)(jax.random.split(rng, self.num_envs))
        info = dict(state.info)
        info["horizon"] = jnp.asarray(self.horizons)
        return state.replace(info=info)

    @functools.cached_property
    def offers(self) -> Offers:
        """The env's declarations, their state functions vmapped over the agents."""
        o = self.env.offers
        bump = None if o.bump is None else jax.vmap(o.bump)
        explore = o.exploration
        if explore is not None:
            explore = dataclasses.replace(explore, stats=jax.vmap(explore.stats))
        return dataclasses.replace(o, bump=bump, exploration=explore)

    def step(self, state: State, action: jax.Array) -> State:
        """action: float32[num_envs, action_size] in [-1, 1]."""
        action = self.env.check_action(action, (self.num_envs,))
        state = jax.vmap(self.env.step_once)(state, action)
        done = state.done > 0

        def reset_some(s: State) -> State:
            if self.env.fixed_start:  # one init and one render for the whole batch, not one per agent
                k = jax.random.PRNGKey(0)
                template = self.env.fresh_state(k, k, jnp.int32(0), jnp.int32(0))
                fresh = jax.vmap(self.env.reset_done, in_axes=(0, None))(s, template)
            else:
                fresh = jax.vmap(self.env.reset_done)(s)
            return _tree_where(done, fresh, s)

        return jax.lax.cond(jnp.any(done), reset_some, lambda s: s, state)
