"""RAE baseline (spec 5): a regularised auto-encoder of the current stacked observation, trained online.

    python -m xsrl_jax.rae env=pendulum seed=0
    python -m xsrl_jax.rae env=pendulum rae.explor=true rae.explor_policy=runs/transfer/pendulum/ground_truth_s0
    python -m xsrl_jax.rae env=pendulum seeds=[0,1,2]      # a population: one vmapped program (xsrl_jax.populations.rae)

As the original ``ae/scriptAE.py``: 32 agents, one Adam step per env step on the current batch (no replay buffer),
input and target = the observation just received; loss per agent ``sum_pixels (x - x_hat)^2 / n_stack +
pp * lambda_z * 0.5 * |z|^2`` with ``pp = 3*64*64 / state_dim``, averaged over the agents; the decoder has Adam's
coupled L2 weight decay (1e-7), the encoder none; lr 1e-4; early stopping as XSRL (spec 3.7). The encoder is alpha's
architecture with output ``state_dim`` and the decoder omega's, ending in a sigmoid.

Data: ``RAE`` takes uniform random actions from the fixed srl start, episodes 500..531 decisions. ``RAE-explor``
(``rae.explor=true``) starts episodes from the random states the env declares (``offers.random_starts``: its mode,
options such as the episode length, e.g. 250..281 decisions from task-mode initial states) and, where the env's
random starts take a policy, at each step flips one coin for the whole batch: with probability 0.5 all agents take
the *stochastic* action of a ground-truth SAC policy saved by ``xsrl_jax.transfer`` (``rae.explor_policy``),
otherwise uniform random actions (spec 5). In an env with a bump test (``offers.bump``), every random action that
would hit a wall is drawn again (on device, ``lax.while_loop``), as the original's rejection loop.

This module is the model, its data and its epoch; the trainer (run directory, checkpoints, loading an encoder) is
:mod:`xsrl_jax.training.train_rae`, the command :mod:`xsrl_jax.cli.rae`.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

import envs_mjx
from envs_mjx.wrappers import staggered_horizons
from xsrl_jax import config
from xsrl_jax import nets as nw
from xsrl_jax.algos import xsrl
from xsrl_jax.algos import xsrl_epoch
from xsrl_jax.config import RAEConfig
from xsrl_jax.errors import RAEError

EXPLOR_STAGGER = 31
MAX_BUMP_TRIES = 500  # spec 3.1: the original's rejection loop asserts after 500 tries


def rae_config(cfg: dict, num_envs: int) -> RAEConfig:
    return config.from_dict(RAEConfig, cfg, "rae", {"num_envs": int(num_envs)})


# ------------------------------------------------------------------------------------------------ the model
class Nets(NamedTuple):
    encoder: nw.Alpha
    decoder: nw.Omega


def make_nets(cfg: RAEConfig, n_stack: int) -> Nets:
    return Nets(encoder=nw.Alpha(out=cfg.state_dim, init=cfg.init, impl=cfg.impl),
                decoder=nw.Omega(out_channels=3 * n_stack, init=cfg.init, impl=cfg.impl))


@struct.dataclass
class RAEState:
    step: jax.Array
    enc: Any
    dec: Any
    enc_opt: optax.OptState
    dec_opt: optax.OptState


@struct.dataclass
class Carry:
    rae: RAEState
    env_state: Any
    key: jax.Array


def _optimizers(cfg: RAEConfig):
    # torch Adam(weight_decay=w): grad + w * param enters the moments (coupled L2), as add_decayed_weights first
    return optax.adam(cfg.lr), optax.chain(optax.add_decayed_weights(cfg.weight_decay), optax.adam(cfg.lr))


def init(cfg: RAEConfig, n_stack: int, key: jax.Array, image_size: int = 64) -> RAEState:
    nets = make_nets(cfg, n_stack)
    k1, k2 = jax.random.split(key)
    enc = nets.encoder.init(k1, jnp.zeros((1, image_size, image_size, 3 * n_stack)))
    dec = nets.decoder.init(k2, jnp.zeros((1, cfg.state_dim)))
    etx, dtx = _optimizers(cfg)
    return RAEState(step=jnp.zeros((), jnp.int32), enc=enc, dec=dec, enc_opt=etx.init(enc), dec_opt=dtx.init(dec))


def loss_fn(nets: Nets, cfg: RAEConfig, enc, dec, o: jax.Array, n_stack: int):
    """spec 5: mean over agents of sum_pixels (x - x_hat)^2 / n_stack + pp * lambda_z * 0.5 * |z|^2.
    o: float32[B, H, W, C] in [0, 1]. Returns (loss, (reconstruction term, latent term))."""
    z = nets.encoder.apply(enc, o)
    x_hat = jax.nn.sigmoid(nets.decoder.apply(dec, z))
    rec = jnp.sum((x_hat - o) ** 2, axis=(1, 2, 3)) / n_stack
    lat = cfg.latent_weight * 0.5 * jnp.sum(z**2, -1)
    return jnp.mean(rec + lat), (jnp.mean(rec), jnp.mean(lat))


def update(nets: Nets, cfg: RAEConfig, st: RAEState, o: jax.Array, n_stack: int):
    etx, dtx = _optimizers(cfg)
    (loss, (rec, lat)), (ge, gd) = jax.value_and_grad(
        lambda e, d: loss_fn(nets, cfg, e, d, o, n_stack), argnums=(0, 1), has_aux=True)(st.enc, st.dec)
    ue, enc_opt = etx.update(ge, st.enc_opt, st.enc)
    ud, dec_opt = dtx.update(gd, st.dec_opt, st.dec)
    st = st.replace(step=st.step + 1, enc=optax.apply_updates(st.enc, ue), dec=optax.apply_updates(st.dec, ud),
                    enc_opt=enc_opt, dec_opt=dec_opt)
    return st, {"loss": loss, "reconstruction": rec, "latent": lat}


# ------------------------------------------------------------------------------------------------------ data
def make_env(env_cfg: dict, cfg: RAEConfig):
    """srl mode (fixed start, 500..531) for RAE; random task-mode starts and 250..281 decisions for RAE-explor,
    with no termination (the SRL scripts pass doneAlive=False)."""
    name = env_cfg["name"]
    if name not in envs_mjx.names():
        raise ValueError(f"unknown env {name!r}; valid names: {envs_mjx.names()}")
    options = dict(env_cfg.get("options") or {})
    if not cfg.explor:
        return envs_mjx.make(name, mode="srl", num_envs=cfg.num_envs, check_actions=False, **options)
    starts = envs_mjx.offers(name).random_starts  # spec 5: the env's random starts and exploration horizon
    if starts is None:
        raise RAEError(f"env {name!r} declares no random starts: RAE-explor needs them")
    for k, v in starts.options:
        options.setdefault(k, v)
    venv = envs_mjx.make(name, mode=starts.mode, num_envs=cfg.num_envs, check_actions=False, **options)
    if starts.mode == "task":  # VecEnv staggers srl horizons only; RAE-explor staggers these too
        venv.horizons = staggered_horizons(venv.config.task_horizon, EXPLOR_STAGGER, cfg.num_envs)
    return venv


def make_step(venv, cfg: RAEConfig, n_stack: int, policy: Callable | None):
    nets = make_nets(cfg, n_stack)
    A = venv.action_size
    has_bump = venv.offers.bump is not None  # no random action hits a wall (spec 5)

    def step(carry: Carry) -> tuple[Carry, dict]:
        key, k_act, k_coin, k_pi, k_bump = jax.random.split(carry.key, 5)
        a = jax.random.uniform(k_act, (cfg.num_envs, A), minval=-1.0, maxval=1.0)
        unresolved = jnp.zeros((), jnp.int32)
        if has_bump:  # spec 3.1/5: uniform actions that would hit a wall are drawn again
            a, _, _, unresolved = xsrl_epoch.resample_bumps(
                lambda aa: venv.offers.bump(carry.env_state, aa),
                lambda k: (jax.random.uniform(k, a.shape, minval=-1.0, maxval=1.0), a), a, a, k_bump,
                MAX_BUMP_TRIES)
        coin = jnp.zeros((), bool)
        if policy is not None:  # one coin for the whole batch (spec 5)
            coin = jax.random.bernoulli(k_coin, cfg.explor_prob)
            a_pi = policy(carry.env_state.obs["ground_truth"], k_pi)
            a = jnp.where(coin, jnp.clip(a_pi, -1.0, 1.0), a)
        env_state = venv.step(carry.env_state, a)
        o = xsrl.pixels_to_input(env_state.info["last_obs"]["pixels"])  # the observation just received
        st, logs = update(nets, cfg, carry.rae, o, n_stack)
        logs["done"] = jnp.sum(env_state.done > 0)
        logs["policy_step"] = coin
        logs["bump_unresolved"] = unresolved
        return Carry(st, env_state, key), logs

    return step


def make_epoch(venv, cfg: RAEConfig, n_stack: int, policy: Callable | None = None):
    step = make_step(venv, cfg, n_stack, policy)

    def epoch(carry: Carry) -> tuple[Carry, dict]:
        return jax.lax.scan(lambda c, _: step(c), carry, None, length=cfg.epoch_steps)

    return epoch


def init_carry(venv, cfg: RAEConfig, key: jax.Array) -> Carry:
    k_init, k_env, k_run = jax.random.split(key, 3)
    st = init(cfg, venv.config.n_stack, k_init, venv.config.image_size)
    return Carry(st, venv.reset(k_env), k_run)


def reconstruction_error(nets: Nets, enc, dec, testset: dict, n_stack: int) -> jax.Array:
    """spec 5 (AE_nextObsEval): sum_pixels (x_hat - x)^2 / n_stack of each stacked observation of the test
    trajectory, averaged over its decisions (the reset observation, entry 0, is left out)."""
    o = xsrl.pixels_to_input(jnp.asarray(testset["observations"][1:]))
    x_hat = jax.nn.sigmoid(nets.decoder.apply(dec, nets.encoder.apply(enc, o)))
    return jnp.mean(jnp.sum((x_hat - o) ** 2, axis=(1, 2, 3)) / n_stack)
