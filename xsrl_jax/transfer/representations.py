"""Representations: frozen maps from an env's observation to a vector, and :class:`ReprEnv`, the Brax env whose
observation is one of them (spec 6, 7).

- ``xsrl``: phi of an XSRL run directory, recurrent, exactly as the original's ``XSRLRunner`` (spec 6.3): at episode
  start ``s_0 = phi(o_0, eps, 0)``, ``eps ~ N(0, 0.02^2)``; after each step ``s_{t+1} = phi(o_t, s_t, a_t)`` with
  the *previous* observation ``o_t`` and the executed action (the state is one observation behind);
- ``rae``: the encoder of an RAE run directory on the current stacked observation (spec 5);
- ``random_network``: an alpha-shaped encoder with frozen random weights, output ``state_dim`` (spec 7);
- ``ground_truth``, ``position`` (pendulum), ``open_loop`` (the decision index): straight from the env (spec 6.5).

Where the env's observation has a ``goal`` (the maze), it is appended. The representation's frozen parameters ride in
the env state once (unbatched), not as compile-time constants of every program. The env resets itself (time limit,
termination); ``info['truncation']`` marks time-limit ends, which Brax SAC drops from the critic loss.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

import envs_mjx
from xsrl_jax import nets as nw
from xsrl_jax.training import train_rae
from xsrl_jax.training import runs
from xsrl_jax.algos import xsrl
from xsrl_jax.config import IMPLS
from xsrl_jax.training.runs import ReprError

REPRS = ("xsrl", "rae", "random_network", "ground_truth", "position", "open_loop")
PIXEL_REPRS = ("xsrl", "rae", "random_network")
RANDOM_NETWORK_STATE_DIM = xsrl.XSRLConfig.state_dim  # XSRL's default state size (paper: 30 for the cheetah)


# ------------------------------------------------------------------------------------------------------ envs
def make_task_env(name: str, pixels: bool = True, **options):
    """``envs_mjx.make(name, mode='task')``; with ``pixels=False`` the frames are not rendered (all zero), as the
    original's state-based baselines use no images (spec 7). ``options`` override the env config."""
    if name not in envs_mjx.names():
        raise ReprError(f"unknown env {name!r}; valid names: {envs_mjx.names()}")
    options = {"check_actions": False, **options}
    if not pixels:
        options["pixels"] = False  # no ray casting at all
    return envs_mjx.make(name, mode="task", **options)


# ------------------------------------------------------------------------------------------- representations
@dataclasses.dataclass(frozen=True)
class Representation:
    """A frozen map from the env's observations to a vector.

    ``reset(frozen, obs, key) -> (feature, s)`` at episode start; ``step(frozen, obs_t, s_t, a_t, obs_next, key) ->
    (feature, s)`` after a step; ``s`` is the recurrent state (``float32[0]`` when there is none), ``frozen`` the
    parameters (a pytree carried once in the env state), ``obs`` the env's observation dict of one agent."""

    name: str
    dim: int
    pixels: bool
    frozen: Any
    reset: Callable
    step: Callable
    state_dim: int = 0  # size of the recurrent state s
    meta: dict = dataclasses.field(default_factory=dict)  # what result.json records about it


def _check_impl(impl: str) -> None:
    valid = ("auto", *IMPLS)
    if impl not in valid:
        raise ReprError(f"repr.impl={impl!r} is not a formulation of the convolutions; valid: {list(valid)}")


def _obs_key_repr(name: str, key: str, env) -> Representation:
    sizes = env.observation_size
    if key not in sizes:
        have = sorted(k for k in sizes if k not in ("pixels",))
        raise ReprError(f"representation {name!r} needs the env observation {key!r}, which env "
                        f"{envs_mjx.name_of(env)} does not have (it has {have})")
    dim = int(np.prod(sizes[key]))
    empty = jnp.zeros((0,), jnp.float32)

    def reset(frozen, obs, key_):
        return obs[key].reshape(dim).astype(jnp.float32), empty

    def step(frozen, obs_t, s, a, obs_next, key_):
        return obs_next[key].reshape(dim).astype(jnp.float32), empty

    return Representation(name, dim, False, {}, reset, step)


def _encoder_repr(name: str, encoder: nn.Module, params, dim: int, meta: dict) -> Representation:
    """Feature = encoder(current stacked observation), no recurrence (RAE, random network; spec 6.3, 7)."""
    empty = jnp.zeros((0,), jnp.float32)

    def enc(frozen, obs):
        return encoder.apply(frozen, xsrl.pixels_to_input(obs["pixels"][None]))[0]

    def reset(frozen, obs, key):
        return enc(frozen, obs), empty

    def step(frozen, obs_t, s, a, obs_next, key):
        return enc(frozen, obs_next), empty

    return Representation(name, dim, True, params, reset, step, meta=meta)


def random_network_repr(env, state_dim: int = RANDOM_NETWORK_STATE_DIM, init: str = "torch",
                        key: jax.Array | None = None, impl: str = "auto") -> Representation:
    """spec 7: alpha's architecture with output ``state_dim``, frozen random weights. ``init``: 'torch' (the code:
    PyTorch defaults) or 'normal' (the paper: weights N(0, 0.02), biases 0)."""
    if init not in ("torch", "normal"):
        raise ReprError(f"random_network init must be 'torch' or 'normal', got {init!r}")
    _check_impl(impl)
    enc = nw.Alpha(out=int(state_dim), init="torch", impl=impl)
    key = jax.random.PRNGKey(0) if key is None else key
    c = 3 * env.config.n_stack
    params = jax.jit(enc.init)(key, jnp.zeros((1, env.config.image_size, env.config.image_size, c)))
    if init == "normal":
        leaves, treedef = jax.tree_util.tree_flatten_with_path(params)
        keys = jax.random.split(jax.random.fold_in(key, 1), len(leaves))
        new = [0.02 * jax.random.normal(k, x.shape, x.dtype) if jax.tree_util.keystr(p).endswith("['kernel']")
               else jnp.zeros_like(x) for (p, x), k in zip(leaves, keys)]
        params = jax.tree_util.tree_unflatten(treedef, new)
    return _encoder_repr("random_network", enc, params, int(state_dim), {"state_dim": int(state_dim), "init": init})


def load_xsrl(run_dir: str, env, state_dim: int | None = None, epoch: int | None = None) -> runs.XSRLRun:
    """phi of an XSRL run directory (``python -m xsrl_jax.train``) for ``env``. Refused (:class:`ReprError`) if
    missing, trained on another env, or of another state dimension."""

    def check(cfg: dict, xcfg: xsrl.XSRLConfig, spec: xsrl.Spec) -> None:
        runs.check_env(cfg, run_dir, env, "XSRL")
        if state_dim is not None and int(state_dim) != xcfg.state_dim:
            raise ReprError(f"XSRL run {run_dir!r} has state dimension {xcfg.state_dim}, not the requested "
                            f"repr.state_dim={state_dim}")
        runs.check_spec(spec, env, run_dir, "XSRL")

    return runs.load_xsrl(run_dir, epoch, check)


def xsrl_repr(env, run_dir: str, state_dim: int | None = None, epoch: int | None = None,
              impl: str = "auto") -> Representation:
    """spec 6.3: the recurrent phi, one observation behind, reset to phi(o_0, eps, 0) at each episode start. ``impl``:
    the formulation of phi's convolutions (:mod:`xsrl_jax.nets`; the same parameters whatever the run trained
    with)."""
    _check_impl(impl)  # before anything is restored
    loaded = load_xsrl(run_dir, env, state_dim, epoch)
    xcfg, A = dataclasses.replace(loaded.xcfg, impl=impl), loaded.spec.action_dim
    nets = xsrl.make_nets(xcfg, loaded.spec)

    def reset(phi, obs, key):
        o = xsrl.pixels_to_input(obs["pixels"][None])
        s0 = xsrl.reset_state(nets, xcfg, phi, o, key, A)[0]
        return s0, s0

    def step(phi, obs_t, s, a, obs_next, key):
        o = xsrl.pixels_to_input(obs_t["pixels"][None])  # o_t: the observation the action was taken on
        s1 = xsrl.phi_apply(nets, phi, o, s[None], a[None].astype(jnp.float32))[0]
        return s1, s1

    meta = {"run_dir": os.path.abspath(run_dir), "epoch": loaded.epoch, "state_dim": xcfg.state_dim,
            "algo": xcfg.algo, "impl": impl}
    return Representation("xsrl", xcfg.state_dim, True, loaded.carry.xsrl.phi, reset, step, state_dim=xcfg.state_dim,
                          meta=meta)


def rae_repr(env, run_dir: str, state_dim: int | None = None, epoch: int | None = None,
             impl: str = "auto") -> Representation:
    """spec 5: RAE's encoder on the current stacked observation; ``impl`` as :func:`xsrl_repr`'s."""
    _check_impl(impl)
    loaded = train_rae.load_encoder(run_dir, env, state_dim, epoch, impl)
    meta = {"run_dir": os.path.abspath(run_dir), "epoch": loaded["epoch"], "state_dim": loaded["state_dim"],
            "explor": loaded["explor"], "impl": impl}
    return _encoder_repr("rae", loaded["encoder"], loaded["params"], loaded["state_dim"], meta)


def make_repr(env, cfg: dict, key: jax.Array | None = None) -> Representation:
    """The representation named ``cfg['name']`` (the ``repr`` config group) for ``env``."""
    cfg = dict(cfg)
    name = cfg.pop("name", None)
    cfg.pop("tag", None)
    if name not in REPRS:
        raise ReprError(f"unknown representation {name!r}; valid: {list(REPRS)}")
    allowed = {"xsrl": {"run_dir", "epoch", "state_dim", "impl"}, "rae": {"run_dir", "epoch", "state_dim", "impl"},
               "random_network": {"state_dim", "init", "impl"}}.get(name, set())
    unknown = sorted(set(cfg) - allowed)
    if unknown:
        raise ReprError(f"unknown option(s) {unknown} for repr {name!r}; valid options: {sorted(allowed)}")
    if name in ("xsrl", "rae"):
        if not cfg.get("run_dir"):
            raise ReprError(f"repr={name} needs repr.run_dir=<a {name.upper()} run directory>")
        fn = xsrl_repr if name == "xsrl" else rae_repr
        return fn(env, cfg["run_dir"], cfg.get("state_dim"), cfg.get("epoch"), cfg.get("impl") or "auto")
    if name == "random_network":
        return random_network_repr(env, int(cfg.get("state_dim") or RANDOM_NETWORK_STATE_DIM), cfg.get("init", "torch"),
                                   key, cfg.get("impl", "auto"))
    key_name = {"ground_truth": "ground_truth", "position": "position", "open_loop": "time"}[name]
    return _obs_key_repr(name, key_name, env)


# --------------------------------------------------------------------------------------------------- the wrapper
class ReprEnv(Env):
    """A Brax env: observation = representation of the wrapped :class:`envs_mjx.PixelEnv` (+ goal).

    ``reset(key)`` / ``step(state, action)`` take one agent (key ``[2]``, action ``[A]``) or a batch (keys
    ``[n, 2]``, actions ``[n, A]``); a batch is vmapped inside, so this env is its own ``wrap_env_fn`` for Brax.
    State: ``pipeline_state = {'env': the wrapped env's state, 'frozen': the representation's parameters}``
    (``frozen`` unbatched); ``info`` has ``truncation``, ``steps`` (the finished episode's length on ``done``),
    ``repr_s`` (recurrent state) and ``rng`` (one key, also for a batch); ``metrics['score']`` is the step's
    increment of the original's score (its sum over an episode is the episode's score).
    """

    def __init__(self, env, representation: Representation):
        self.env = env
        self.repr = representation
        self.has_goal = "goal" in env.observation_size
        self._goal_dim = int(np.prod(env.observation_size["goal"])) if self.has_goal else 0

    # -- properties
    @property
    def observation_size(self) -> int:
        return self.repr.dim + self._goal_dim

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def backend(self) -> str:
        return self.env.backend

    @property
    def horizon(self) -> int:
        return int(self.env.config.task_horizon)

    @property
    def unwrapped(self):
        return self

    # -- the representation, on one agent or vmapped over a batch (frozen params unbatched)
    def _repr_reset(self, frozen, obs, key, batched):
        if not batched:
            return self.repr.reset(frozen, obs, key)
        keys = jax.random.split(key, jax.tree.leaves(obs)[0].shape[0])
        return jax.vmap(self.repr.reset, in_axes=(None, 0, 0))(frozen, obs, keys)

    def _repr_step(self, frozen, obs_t, s, a, obs_next, key, batched):
        if not batched:
            return self.repr.step(frozen, obs_t, s, a, obs_next, key)
        keys = jax.random.split(key, a.shape[0])
        return jax.vmap(self.repr.step, in_axes=(None, 0, 0, 0, 0, 0))(frozen, obs_t, s, a, obs_next, keys)

    def _features(self, feat, obs):
        if self.has_goal:
            goal = obs["goal"].reshape(feat.shape[:-1] + (-1,)).astype(jnp.float32)
            return jnp.concatenate([feat, goal], -1)
        return feat

    # -- brax API
    def reset(self, rng: jax.Array) -> State:
        """rng: one key ``[2]`` (one agent) or ``[n, 2]`` (a batch of n agents)."""
        frozen = self.repr.frozen
        batched = rng.ndim == 2
        if batched:  # agent i's env from key i; one key for the batch's representation noise (info['rng'])
            inner = jax.vmap(self.env.reset)(rng)
            k_repr, k_next = jax.random.split(jax.random.fold_in(rng[0], 0x5E))
        else:
            k_env, k_repr, k_next = jax.random.split(rng, 3)
            inner = self.env.reset(k_env)
        feat, s = self._repr_reset(frozen, inner.obs, k_repr, batched)
        zero = jnp.zeros(rng.shape[:-1], jnp.float32)
        info = {"truncation": zero, "steps": jnp.zeros(rng.shape[:-1], jnp.int32), "repr_s": s, "rng": k_next}
        return State(pipeline_state={"env": inner, "frozen": frozen}, obs=self._features(feat, inner.obs),
                     reward=zero, done=zero, metrics={"score": zero}, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        """action: ``[A]`` (one agent) or ``[n, A]`` (a batch) in [-1, 1]."""
        frozen = state.pipeline_state["frozen"]
        inner = state.pipeline_state["env"]
        batched = action.ndim == 2
        if batched:  # the agents' resets only run on the steps where some agent is done (VecEnv)
            new = envs_mjx.VecEnv(self.env, action.shape[0]).step(inner, action)
        else:
            new = self.env.step(inner, action)
        key, k_step, k_reset = jax.random.split(state.info["rng"], 3)
        done = new.done > 0
        s = state.info["repr_s"]
        feat, s_new = self._repr_step(frozen, inner.obs, s, action, new.obs, k_step, batched)
        # an episode that ended was replaced by a new one: its first observation gets s_0 (spec 6.3)

        def with_resets():
            f0, s0 = self._repr_reset(frozen, new.obs, k_reset, batched)
            pick = lambda a, b: jnp.where(done.reshape(done.shape + (1,) * (a.ndim - done.ndim)), a, b)  # noqa
            return pick(f0, feat), pick(s0, s_new)

        feat, s_new = jax.lax.cond(jnp.any(done), with_resets, lambda: (feat, s_new))
        metrics = dict(state.metrics)
        metrics["score"] = new.info["last"]["score"] - inner.info["score"]
        info = {"truncation": new.info["truncation"], "steps": new.info["last"]["steps"], "repr_s": s_new,
                "rng": key}
        return State(pipeline_state={"env": new, "frozen": frozen}, obs=self._features(feat, new.obs),
                     reward=new.reward, done=new.done, metrics=metrics, info=info)
