"""SAC (Brax) on a representation env: training and deterministic evaluation (spec 6.2, 6.6). The settings and
networks are :mod:`xsrl_jax.algos.sac`'s, saved policies :mod:`xsrl_jax.training.policies`' (their names are
re-exported here).
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import numpy as np
from brax.training import acting
from brax.training.agents.sac import train as sac_train

from xsrl_jax.algos.sac import (gradient_steps, leaky_relu, make_sac_networks, policy_template,  # noqa: F401
                                prefill_env_steps, sac_config)
from xsrl_jax.config import SACConfig
from xsrl_jax.training.policies import load_policy, save_policy  # noqa: F401
from xsrl_jax.transfer import brax_compat


def train_sac(env, sac: SACConfig, seed: int, progress_fn: Callable[[int, dict], None] = lambda *a: None):
    """``brax.training.agents.sac.train`` on ``env``. Returns (make_policy, params, last metrics)."""
    brax_compat.install()

    def wrap(e, episode_length=None, action_repeat=1, randomization_fn=None):
        if randomization_fn is not None:
            raise ValueError("domain randomisation is not supported by ReprEnv")
        return e  # ReprEnv batches itself; it resets and limits its episodes itself

    return sac_train.train(
        environment=env, num_timesteps=sac.num_timesteps, episode_length=env.horizon, wrap_env=True,
        wrap_env_fn=wrap, action_repeat=1, num_envs=sac.num_envs, num_eval_envs=sac.num_eval_envs,
        learning_rate=sac.learning_rate, discounting=sac.discount(env.env.config.action_repeat), seed=int(seed),
        batch_size=sac.batch_size, num_evals=sac.num_evals, normalize_observations=sac.normalize_observations,
        reward_scaling=sac.reward_scaling, tau=sac.tau, min_replay_size=sac.min_replay_size,
        max_replay_size=sac.max_replay_size, grad_updates_per_step=sac.grad_updates_per_step,
        deterministic_eval=True, network_factory=functools.partial(make_sac_networks, hidden=sac.hidden),
        progress_fn=progress_fn)


def evaluate_policy(env, make_policy, params, episodes: int, key: jax.Array) -> dict[str, np.ndarray]:
    """``episodes`` deterministic episodes (in parallel) from fresh resets, each scored as the original (spec 6.6):
    returns per-episode ``score``, ``reward`` (return) and ``length``."""
    brax_compat.install()
    ev = acting.Evaluator(env, functools.partial(make_policy, deterministic=True), num_eval_envs=int(episodes),
                          episode_length=env.horizon, action_repeat=1, key=key)
    m = ev.run_evaluation(params, {}, aggregate_episodes=False)
    return {"score": np.asarray(m["eval/episode_score"]), "reward": np.asarray(m["eval/episode_reward"]),
            "length": np.asarray(m.get("eval/avg_episode_length", np.nan))}
