"""Transfer: SAC (Brax) on a frozen representation of the MJX pixel envs (spec 6, 7).

    python -m xsrl_jax.transfer env=pendulum repr=xsrl repr.run_dir=runs/pendulum_xsrl_s0 seed=0
    python -m xsrl_jax.transfer -m env=pendulum repr=ground_truth,position,open_loop,random_network seed=0,1

:class:`ReprEnv` is a Brax env whose observation is a representation of the wrapped env's observation:

- ``xsrl``: phi of an XSRL run directory, recurrent, exactly as the original's ``XSRLRunner`` (spec 6.3): at episode
  start ``s_0 = phi(o_0, eps, 0)``, ``eps ~ N(0, 0.02^2)``; after each step ``s_{t+1} = phi(o_t, s_t, a_t)`` with
  the *previous* observation ``o_t`` and the executed action (the state is one observation behind);
- ``rae``: the encoder of an RAE run directory on the current stacked observation (spec 5);
- ``random_network``: an alpha-shaped encoder with frozen random weights, output ``state_dim`` (spec 7);
- ``ground_truth``, ``position`` (pendulum), ``open_loop`` (the decision index): straight from the env (spec 6.5).

Where the env's observation has a ``goal`` (the maze), it is appended. The representation's frozen parameters ride in
the env state once (unbatched), not as compile-time constants of every program. The env resets itself (time limit,
termination); ``info['truncation']`` marks time-limit ends, which Brax SAC drops from the critic loss.

A run directory holds ``config.json``, TensorBoard events and ``metrics.jsonl`` (the learning curve: ``eval/score``
= the original's score of 10 deterministic episodes), the final policy (``policy/``, Orbax) and ``result.json``
(the score of ``final_episodes`` deterministic episodes, normalised as Table 4).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import os
import time
from typing import Any, Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

import envs_mjx
from xsrl_jax import brax_compat, compile_cache
from xsrl_jax import networks as nw
from xsrl_jax import xsrl
from xsrl_jax.checkpoint import Checkpointer, CheckpointError, template

REPRS = ("xsrl", "rae", "random_network", "ground_truth", "position", "open_loop")
PIXEL_REPRS = ("xsrl", "rae", "random_network")
# spec 6.7: y_norm = (y - lo) / (hi - lo), the open-loop and ground-truth averages of the original (rl/plot.py)
SCORE_RANGE = {"cheetah": (7.6, 2646.0), "pendulum": (-312.0, 894.0), "maze": (0.0, 1.0)}
# what the score is (spec 6.6)
SCORE_NAME = {"cheetah": "accumulated progress", "pendulum": "return", "maze": "success within the horizon"}
LABELS = {"xsrl": "XSRL", "xsrl_maxent": "XSRL-MaxEnt", "xsrl_random": "XSRL-random", "rae": "RAE",
          "rae_explor": "RAE-explor", "random_network": "random network", "ground_truth": "ground truth",
          "position": "position", "open_loop": "open-loop"}


class ReprError(ValueError):
    """A representation that cannot be built: missing or mismatched run directory, unknown name, ..."""


def normalise_score(env_name: str, score):
    """spec 6.7: (score - lo) / (hi - lo) with the original's constants."""
    if env_name not in SCORE_RANGE:
        raise ValueError(f"no normalisation constants for env {env_name!r}; known: {sorted(SCORE_RANGE)}")
    lo, hi = SCORE_RANGE[env_name]
    return (np.asarray(score, np.float64) - lo) / (hi - lo)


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


def _obs_key_repr(name: str, key: str, env) -> Representation:
    sizes = env.observation_size
    if key not in sizes:
        have = sorted(k for k in sizes if k not in ("pixels",))
        raise ReprError(f"representation {name!r} needs the env observation {key!r}, which env "
                        f"{type(env).__name__.lower()} does not have (it has {have})")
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


def random_network_repr(env, state_dim: int = 20, init: str = "torch", key: jax.Array | None = None,
                        impl: str = "auto") -> Representation:
    """spec 7: alpha's architecture with output ``state_dim``, frozen random weights. ``init``: 'torch' (the code:
    PyTorch defaults) or 'normal' (the paper: weights N(0, 0.02), biases 0)."""
    if init not in ("torch", "normal"):
        raise ReprError(f"random_network init must be 'torch' or 'normal', got {init!r}")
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


def _read_run_config(run_dir: str, what: str, train_cmd: str) -> dict:
    path = os.path.join(run_dir, "config.json")
    if not os.path.isdir(run_dir):
        raise ReprError(f"{what} run directory {run_dir!r} does not exist; train one with `{train_cmd}`")
    if not os.path.exists(path):
        raise ReprError(f"{run_dir!r} is not a {what} run directory (no config.json); train one with `{train_cmd}`")
    with open(path) as f:
        return json.load(f)


def _check_env(run_cfg: dict, run_dir: str, env, what: str) -> None:
    run_env = run_cfg.get("env", {}).get("name")
    want = _env_name(env)
    if run_env != want:
        raise ReprError(f"{what} run {run_dir!r} was trained on env {run_env!r}, not on {want!r}: "
                        f"a representation only transfers to the env it was learned on")


def _env_name(env) -> str:
    for name in envs_mjx.names():
        if type(env).__name__.lower() == name:
            return name
    return type(env).__name__.lower()


def _restore(ckpt_dir: str, target, epoch: int | None, run_dir: str, what: str):
    ckpt = Checkpointer(ckpt_dir)
    try:
        if ckpt.latest_step() is None:
            raise ReprError(f"{what} run {run_dir!r} has no checkpoint in {ckpt_dir} (was it killed before its "
                            f"first epoch?)")
        try:
            return ckpt.restore(target, step=epoch)
        except CheckpointError as e:
            raise ReprError(f"{what} run {run_dir!r}: its checkpoint does not match its config.json (state "
                            f"dimension, env or algorithm changed?): {e}") from e
    finally:
        ckpt.close()


def load_xsrl(run_dir: str, env, state_dim: int | None = None, epoch: int | None = None) -> dict:
    """phi of an XSRL run directory (``python -m xsrl_jax.train``): ``{'nets', 'xcfg', 'spec', 'phi', 'epoch',
    'config'}``. Refused (:class:`ReprError`) if missing, trained on another env, or of another state dimension."""
    from xsrl_jax import train

    cfg = _read_run_config(run_dir, "XSRL", "python -m xsrl_jax.train env=... seed=...")
    if "algo" not in cfg:
        other = " (an RAE run? use repr=rae)" if "rae" in cfg else ""
        raise ReprError(f"{run_dir!r} is not an XSRL run directory: its config.json has no 'algo' section{other}")
    _check_env(cfg, run_dir, env, "XSRL")
    num_envs = int(cfg["num_envs"])
    xcfg = train.algo_config(cfg["algo"], num_envs)
    if state_dim is not None and int(state_dim) != xcfg.state_dim:
        raise ReprError(f"XSRL run {run_dir!r} has state dimension {xcfg.state_dim}, not the requested "
                        f"repr.state_dim={state_dim}")
    venv = train.make_env(cfg["env"], num_envs)
    spec = xsrl.Spec(n_stack=venv.config.n_stack, action_dim=venv.action_size, image_size=venv.config.image_size)
    _check_spec(spec, env, run_dir, "XSRL")
    target = template(lambda k: xsrl.init_carry(venv, xcfg, spec, k), jax.random.PRNGKey(0))
    carry, meta = _restore(os.path.join(run_dir, "checkpoints"), target, epoch, run_dir, "XSRL")
    return {"nets": xsrl.make_nets(xcfg, spec), "xcfg": xcfg, "spec": spec, "phi": carry.xsrl.phi,
            "epoch": int(meta["epoch"]), "config": cfg}


def _check_spec(spec, env, run_dir: str, what: str) -> None:
    got = (spec.n_stack, spec.action_dim, spec.image_size)
    want = (env.config.n_stack, env.action_size, env.config.image_size)
    if got != want:
        raise ReprError(f"{what} run {run_dir!r} was trained with (n_stack, action_dim, image_size) = {got}, "
                        f"the env here has {want}")


def xsrl_repr(env, run_dir: str, state_dim: int | None = None, epoch: int | None = None) -> Representation:
    """spec 6.3: the recurrent phi, one observation behind, reset to phi(o_0, eps, 0) at each episode start."""
    loaded = load_xsrl(run_dir, env, state_dim, epoch)
    nets, xcfg, A = loaded["nets"], loaded["xcfg"], loaded["spec"].action_dim

    def reset(phi, obs, key):
        o = xsrl.pixels_to_input(obs["pixels"][None])
        s0 = xsrl.reset_state(nets, xcfg, phi, o, key, A)[0]
        return s0, s0

    def step(phi, obs_t, s, a, obs_next, key):
        o = xsrl.pixels_to_input(obs_t["pixels"][None])  # o_t: the observation the action was taken on
        s1 = xsrl.phi_apply(nets, phi, o, s[None], a[None].astype(jnp.float32))[0]
        return s1, s1

    meta = {"run_dir": os.path.abspath(run_dir), "epoch": loaded["epoch"], "state_dim": xcfg.state_dim,
            "algo": xcfg.algo}
    return Representation("xsrl", xcfg.state_dim, True, loaded["phi"], reset, step, state_dim=xcfg.state_dim,
                          meta=meta)


def rae_repr(env, run_dir: str, state_dim: int | None = None, epoch: int | None = None) -> Representation:
    from xsrl_jax import rae

    loaded = rae.load_encoder(run_dir, env, state_dim, epoch)
    meta = {"run_dir": os.path.abspath(run_dir), "epoch": loaded["epoch"], "state_dim": loaded["state_dim"],
            "explor": loaded["explor"]}
    return _encoder_repr("rae", loaded["encoder"], loaded["params"], loaded["state_dim"], meta)


def make_repr(env, cfg: dict, key: jax.Array | None = None) -> Representation:
    """The representation named ``cfg['name']`` (the ``repr`` config group) for ``env``."""
    cfg = dict(cfg)
    name = cfg.pop("name", None)
    cfg.pop("tag", None)
    if name not in REPRS:
        raise ReprError(f"unknown representation {name!r}; valid: {list(REPRS)}")
    allowed = {"xsrl": {"run_dir", "epoch", "state_dim"}, "rae": {"run_dir", "epoch", "state_dim"},
               "random_network": {"state_dim", "init", "impl"}}.get(name, set())
    unknown = sorted(set(cfg) - allowed)
    if unknown:
        raise ReprError(f"unknown option(s) {unknown} for repr {name!r}; valid options: {sorted(allowed)}")
    if name in ("xsrl", "rae"):
        if not cfg.get("run_dir"):
            raise ReprError(f"repr={name} needs repr.run_dir=<a {name.upper()} run directory>")
        fn = xsrl_repr if name == "xsrl" else rae_repr
        return fn(env, cfg["run_dir"], cfg.get("state_dim"), cfg.get("epoch"))
    if name == "random_network":
        return random_network_repr(env, int(cfg.get("state_dim") or 20), cfg.get("init", "torch"), key,
                                   cfg.get("impl", "auto"))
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


# --------------------------------------------------------------------------------------------------------- SAC
@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Brax SAC settings; defaults: the original's where Brax allows them (spec 6.2)."""

    num_timesteps: int = 3_000_000  # env steps (decisions) in all
    num_envs: int = 125  # 125 envs and 16 gradient steps per actor step = the original's 64 per 2 x 250 steps
    grad_updates_per_step: int = 16
    batch_size: int = 256
    learning_rate: float = 5e-4  # actor and critic (Brax: temperature fixed at 3e-4)
    discounting: float | None = None  # None: 0.99 ** action_repeat (0.96059601 pendulum/cheetah, 0.99 maze)
    tau: float = 0.02
    max_replay_size: int = 100_000
    min_replay_size: int = 50_000  # warm-up transitions before any update
    hidden: tuple[int, ...] = (128, 512, 128)
    normalize_observations: bool = True  # running mean/std, clipped to +-200 before and +-10 after (spec 6.2)
    num_evals: int = 100
    num_eval_envs: int = 10  # deterministic episodes per learning-curve point (spec 6.6)
    reward_scaling: float = 1.0

    def __post_init__(self):
        if self.min_replay_size >= self.num_timesteps:
            raise ValueError(f"min_replay_size ({self.min_replay_size}) must be < num_timesteps "
                             f"({self.num_timesteps}): no update would happen")
        if self.num_evals < 1:
            raise ValueError("num_evals must be >= 1 (with 2 or more, the first one is before training)")

    def discount(self, action_repeat: int) -> float:
        return float(self.discounting) if self.discounting is not None else 0.99 ** action_repeat


def sac_config(cfg: dict) -> SACConfig:
    cfg = dict(cfg)
    fields = {f.name for f in dataclasses.fields(SACConfig)}
    unknown = sorted(set(cfg) - fields)
    if unknown:
        raise ValueError(f"unknown sac option(s) {unknown}; valid options: {sorted(fields)}")
    if "hidden" in cfg:
        cfg["hidden"] = tuple(int(h) for h in cfg["hidden"])
    return SACConfig(**cfg)


def leaky_relu(x):
    """LeakyReLU(0.2) as every network of the original (spec 6.1)."""
    return nn.leaky_relu(x, negative_slope=nw.LEAKY)


def make_sac_networks(observation_size: int, action_size: int, preprocess_observations_fn=None,
                      hidden: tuple[int, ...] = (128, 512, 128)):
    """Brax SAC networks with the original's hidden sizes and activation; when the observations are normalised,
    they are clipped to +-200 before and +-10 after the normalisation as the original's normaliser does."""
    from brax.training import types
    from brax.training.acme import running_statistics
    from brax.training.agents.sac import networks as sac_networks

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


def train_sac(env: ReprEnv, sac: SACConfig, seed: int, progress_fn: Callable[[int, dict], None] = lambda *a: None):
    """``brax.training.agents.sac.train`` on ``env``. Returns (make_policy, params, last metrics)."""
    from brax.training.agents.sac import train as sac_train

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


def evaluate_policy(env: ReprEnv, make_policy, params, episodes: int, key: jax.Array) -> dict[str, np.ndarray]:
    """``episodes`` deterministic episodes (in parallel) from fresh resets, each scored as the original (spec 6.6):
    returns per-episode ``score``, ``reward`` (return) and ``length``."""
    from brax.training import acting

    brax_compat.install()
    ev = acting.Evaluator(env, functools.partial(make_policy, deterministic=True), num_eval_envs=int(episodes),
                          episode_length=env.horizon, action_repeat=1, key=key)
    m = ev.run_evaluation(params, {}, aggregate_episodes=False)
    return {"score": np.asarray(m["eval/episode_score"]), "reward": np.asarray(m["eval/episode_reward"]),
            "length": np.asarray(m.get("eval/avg_episode_length", np.nan))}


# ------------------------------------------------------------------------------------------- saved policies
def policy_template(obs_size: int, action_size: int, hidden=(128, 512, 128), normalize: bool = True):
    """The pytree (normaliser state, policy params) that a saved policy holds, for restoring it, and the networks."""
    from brax.training.acme import running_statistics, specs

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
    from brax.training.agents.sac import networks as sac_networks

    res_path = os.path.join(run_dir, "config.json")
    if not os.path.exists(res_path):
        raise ReprError(f"{run_dir!r} is not a transfer run directory (no config.json); train one with "
                        f"`python -m xsrl_jax.transfer env=... repr=ground_truth`")
    with open(res_path) as f:
        cfg = json.load(f)
    if env_name is not None and cfg["env"]["name"] != env_name:
        raise ReprError(f"transfer run {run_dir!r} is for env {cfg['env']['name']!r}, not {env_name!r}")
    if repr_name is not None and cfg["repr"]["name"] != repr_name:
        raise ReprError(f"transfer run {run_dir!r} uses repr {cfg['repr']['name']!r}, not {repr_name!r}")
    ck = Checkpointer(os.path.join(run_dir, "policy"))
    if ck.latest_step() is None:
        raise ReprError(f"transfer run {run_dir!r} has no saved policy (did it finish?)")
    with open(os.path.join(ck.directory, "0", "meta.json")) as f:
        meta = json.load(f)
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


# --------------------------------------------------------------------------------------------------------- run
def _label(rep: Representation) -> str:
    if rep.name == "xsrl":
        return LABELS.get(rep.meta.get("algo", "xsrl"), rep.meta.get("algo", "xsrl"))
    if rep.name == "rae":
        return LABELS["rae_explor" if rep.meta.get("explor") else "rae"]
    return LABELS[rep.name]


def run(cfg: dict) -> dict:
    """A transfer run from a plain config dict (the resolved Hydra config); returns result.json's content."""
    from xsrl_jax.logging import RunLogger

    for noisy in ("absl", "jax._src.xla_bridge", "orbax"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    compile_cache.enable(cfg.get("compile_cache"))
    env_cfg = cfg["env"]
    sac = sac_config(cfg["sac"])  # bad keys fail before anything is built
    repr_cfg = dict(cfg["repr"])
    if repr_cfg.get("name") not in REPRS:
        raise ReprError(f"unknown representation {repr_cfg.get('name')!r}; valid: {list(REPRS)}")
    seed = int(cfg["seed"])
    env = make_task_env(env_cfg["name"], pixels=repr_cfg["name"] in PIXEL_REPRS, **dict(env_cfg.get("options") or {}))
    rep = make_repr(env, repr_cfg, jax.random.fold_in(jax.random.PRNGKey(seed), 7))
    renv = ReprEnv(env, rep)
    run_dir = cfg["run_dir"]
    if os.path.exists(os.path.join(run_dir, "result.json")) and not cfg.get("overwrite", False):
        raise ReprError(f"{run_dir} already holds a finished transfer run (result.json); pass overwrite=true or "
                        f"choose another run_dir")
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump(cfg, f, indent=1, default=str)

    logger = RunLogger(run_dir, tensorboard=bool(cfg.get("tensorboard", True)))
    env_name = env_cfg["name"]
    t0 = time.perf_counter()
    curve = []

    def progress(step: int, metrics: dict) -> None:
        score = float(metrics.get("eval/episode_score", np.nan))
        row = {"eval/score": score, "eval/score_normalised": float(normalise_score(env_name, score)),
               "eval/score_std": float(metrics.get("eval/episode_score_std", np.nan)),
               "eval/return": float(metrics.get("eval/episode_reward", np.nan)),
               "gradient_steps": gradient_steps(sac, step), "walltime_s": time.perf_counter() - t0}
        for k in ("training/critic_loss", "training/actor_loss", "training/alpha", "training/sps"):
            if k in metrics:
                row[k] = float(metrics[k])
        curve.append({"env_steps": int(step), **row})
        logger.scalars(int(step), row)
        if cfg.get("progress", True):
            print(f"[transfer] env steps {step}: score {score:.2f} (normalised {row['eval/score_normalised']:.3f})",
                  flush=True)

    try:
        make_policy, params, _ = train_sac(renv, sac, seed, progress)
        train_time = time.perf_counter() - t0
        n_final = int(cfg.get("final_episodes", 100))
        if n_final == sac.num_eval_envs and curve:
            # Brax's last evaluation already is n_final deterministic episodes of the final policy
            last = curve[-1]
            final = {"score": None, "mean": last["eval/score"], "std": last["eval/score_std"],
                     "reward": last["eval/return"]}
        else:
            ep = evaluate_policy(renv, make_policy, params, n_final, jax.random.PRNGKey(seed + 10_000))
            final = {"score": ep["score"].tolist(), "mean": float(np.mean(ep["score"])),
                     "std": float(np.std(ep["score"])), "reward": float(np.mean(ep["reward"]))}
        eval_time = time.perf_counter() - t0 - train_time
        score = float(final["mean"])
        save_policy(run_dir, params, {"obs_size": renv.observation_size, "action_size": renv.action_size,
                                      "hidden": list(sac.hidden), "normalize": sac.normalize_observations,
                                      "env": env_name, "repr": rep.name})
        result = {
            "env": env_name, "repr": rep.name, "label": _label(rep), "seed": seed, "repr_meta": rep.meta,
            "score_name": SCORE_NAME.get(env_name, "score"), "final_episodes": n_final,
            "final_score": score, "final_score_std": float(final["std"]),
            "final_score_normalised": float(normalise_score(env_name, score)),
            "final_return": float(final["reward"]), "final_scores": final["score"],
            "env_steps": int(sac.num_timesteps), "gradient_steps": gradient_steps(sac, curve[-1]["env_steps"])
            if curve else 0, "train_time_s": train_time, "eval_time_s": eval_time,
            "obs_size": renv.observation_size, "curve": curve,
        }
        logger.scalars(int(curve[-1]["env_steps"]) if curve else 0,
                       {"final/score": score, "final/score_normalised": result["final_score_normalised"]})
    finally:
        logger.close()
    with open(os.path.join(run_dir, "result.json"), "w") as f:
        json.dump(result, f, indent=1)
    return result


def _register_resolvers() -> None:
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("basename"):
        OmegaConf.register_new_resolver("basename", lambda p: os.path.basename(os.path.normpath(str(p))) if p else "")


def main() -> None:
    """``python -m xsrl_jax.transfer``: checks, refusals and Ctrl-C in xsrl_jax/cli_config.py."""
    from xsrl_jax import cli_config  # cli: call site

    _register_resolvers()
    cli_config.cli("transfer", "conf_transfer", "config", run, checks=cli_config.check_transfer, errors=(ReprError,),
                   resume_hint=False, report=lambda r: print(json.dumps(
                       {k: v for k, v in r.items() if k not in ("curve", "final_scores")}, indent=1)))


if __name__ == "__main__":
    main()
