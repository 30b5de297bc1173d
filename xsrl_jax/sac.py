"""SAC (Brax) on a representation env: settings, networks with the original's sizes, training, deterministic
evaluation, and saved policies (spec 6.2, 6.6).

The networks are Brax's with the original's hidden sizes and LeakyReLU(0.2); observations are normalised as the
original (clipped to +-200 before and +-10 after). A transfer run saves its final policy under ``policy/`` (Orbax);
:func:`load_policy` reads it back (RAE-explor acts with a ground-truth one).
"""

from __future__ import annotations

import functools
import os
from typing import Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from brax.training import acting, types
from brax.training.acme import running_statistics, specs
from brax.training.agents.sac import networks as sac_networks
from brax.training.agents.sac import train as sac_train

from xsrl_jax import brax_compat, config, runs
from xsrl_jax import networks as nw
from xsrl_jax.checkpoint import Checkpointer, CheckpointError
from xsrl_jax.config import SACConfig
from xsrl_jax.runs import ReprError


def sac_config(cfg: dict) -> SACConfig:
    return config.from_dict(SACConfig, cfg, "sac", tuples=("hidden",))


def leaky_relu(x):
    """LeakyReLU(0.2) as every network of the original (spec 6.1)."""
    return nn.leaky_relu(x, negative_slope=nw.LEAKY)


def make_sac_networks(observation_size: int, action_size: int, preprocess_observations_fn=None,
                      hidden: tuple[int, ...] = (128, 512, 128)):
    """Brax SAC networks with the original's hidden sizes and activation; when the observations are normalised,
    they are clipped to +-200 before and +-10 after the normalisation as the original's normaliser does."""
    pre = preprocess_observations_fn or types.identity_observation_preprocessor
    if pre is running_statistics.normalize:
        def pre(x, p, _norm=running_statistics.normalize):  # noqa: F811
            return jnp.clip(_norm(jnp.clip(x, -200.0, 200.0), p), -10.0, 10.0)
    return sac_networks.make_sac_networks(observation_size, action_size, preprocess_observations_fn=pre,
                                          hidden_layer_sizes=tuple(hidden), activation=leaky_relu)


def prefill_env_steps(sac: SACConfig) -> int:
    return -(-sac.min_replay_size // sac.num_envs) * sac.num_envs


def gradient_steps(sac: SACConfig, env_steps: int) -> int:
    """Gradient steps Brax SAC has taken after ``env_steps`` env steps (Fig. 7's x axis)."""
    return max(0, (int(env_steps) - prefill_env_steps(sac)) // sac.num_envs) * sac.grad_updates_per_step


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


# ------------------------------------------------------------------------------------------- saved policies
def policy_template(obs_size: int, action_size: int, hidden=(128, 512, 128), normalize: bool = True):
    """The pytree (normaliser state, policy params) that a saved policy holds, for restoring it, and the networks."""
    nets = make_sac_networks(obs_size, action_size, running_statistics.normalize if normalize else None,
                             hidden=tuple(hidden))
    norm = running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32")))
    return (norm, nets.policy_network.init(jax.random.PRNGKey(0))), nets


def save_policy(run_dir: str, params, meta: dict) -> None:
    with Checkpointer(os.path.join(run_dir, "policy"), max_to_keep=1) as ck:
        ck.save(0, jax.tree.map(np.asarray, params), meta)


def load_policy(run_dir: str, deterministic: bool = False, env_name: str | None = None,
                repr_name: str | None = None):
    """A policy saved by a transfer run: ``(policy_fn(obs, key) -> action, meta)``. With ``env_name`` /
    ``repr_name``, a run of another env or representation is refused."""
    cfg = runs.read_config(run_dir, "transfer", "python -m xsrl_jax.transfer env=... repr=ground_truth")
    if env_name is not None and cfg["env"]["name"] != env_name:
        raise ReprError(f"transfer run {run_dir!r} is for env {cfg['env']['name']!r}, not {env_name!r}")
    if repr_name is not None and cfg["repr"]["name"] != repr_name:
        raise ReprError(f"transfer run {run_dir!r} uses repr {cfg['repr']['name']!r}, not {repr_name!r}")
    ck = Checkpointer(os.path.join(run_dir, "policy"))
    if ck.latest_step() is None:
        raise ReprError(f"transfer run {run_dir!r} has no saved policy (did it finish?)")
    meta = ck.read_meta(ck.latest_step())
    template, nets = policy_template(int(meta["obs_size"]), int(meta["action_size"]), tuple(meta["hidden"]),
                                     bool(meta.get("normalize", True)))
    try:
        params, meta = ck.restore(template)
    except CheckpointError as e:
        raise ReprError(f"transfer run {run_dir!r}: its saved policy does not match its config: {e}") from e
    finally:
        ck.close()
    policy = sac_networks.make_inference_fn(nets)(params, deterministic=deterministic)
    return (lambda obs, key: policy(obs, key)[0]), meta
