"""SAC's settings and networks (Brax's, with the original's sizes and LeakyReLU(0.2); spec 6.1, 6.2) and its step
arithmetic; the training itself is in :mod:`xsrl_jax.transfer.sac` (solo) and :mod:`xsrl_jax.populations.sac`.

Observations are normalised as the original (clipped to +-200 before and +-10 after).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
from brax.training import types
from brax.training.acme import running_statistics, specs
from brax.training.agents.sac import networks as sac_networks

from xsrl_jax import config
from xsrl_jax import nets as nw
from xsrl_jax.config import SACConfig

__all__ = ["sac_config", "leaky_relu", "make_sac_networks", "prefill_env_steps", "gradient_steps",
           "policy_template"]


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


def policy_template(obs_size: int, action_size: int, hidden=(128, 512, 128), normalize: bool = True):
    """The pytree (normaliser state, policy params) that a saved policy holds, for restoring it, and the networks."""
    nets = make_sac_networks(obs_size, action_size, running_statistics.normalize if normalize else None,
                             hidden=tuple(hidden))
    norm = running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32")))
    return (norm, nets.policy_network.init(jax.random.PRNGKey(0))), nets
