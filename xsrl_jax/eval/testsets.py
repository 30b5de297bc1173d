"""Test datasets, the next-frame prediction error and the probes of a representation on them (spec 3.9, 8): the
library behind the trainers' per-epoch measures and the ``xsrl_jax.evaluate`` CLI.

A test dataset is one scripted trajectory of ``N`` decisions (spec 8: the original's files are lost and no code
made them; they held ~400 physics steps = 100 decisions of a trained SAC policy), run by the controller the env
declares (``env.offers.testset``: its mode, length and controller, e.g. an energy-pumping swing-up). Saved as
``.npz`` with ``observations: uint8[N+1, 3*n_stack, 64, 64]`` (entry 0 = reset obs), ``actions: float32[N, A]`` and
``measures: float32[N+1, D]`` (ground truth), regenerated from a fixed seed when missing.
"""

from __future__ import annotations

import dataclasses
import fcntl
import functools
import json
import os
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from envs_mjx.base import check_range
from xsrl_jax.eval import probes
from xsrl_jax.algos import xsrl

TESTSET_SEED = 115  # spec 8: the original's seed_testDataset

NOT_IN_TESTSET = ("srl_horizon", "srl_stagger", "task_horizon", "check_actions")  # env options that do not change
# what a test trajectory shows


def make_testset(name: str, options: dict | None = None, decisions: int | None = None,
                 seed: int = TESTSET_SEED) -> dict[str, np.ndarray]:
    script = envs_mjx.offers(name).testset  # the env's scripted trajectory: its mode, length and controller
    if script is None:
        raise ValueError(f"env {name!r} declares no test-set script; envs with one: "
                         f"{[n for n in envs_mjx.names() if envs_mjx.offers(n).testset is not None]}")
    decisions = decisions or script.decisions
    options = {k: v for k, v in (options or {}).items() if k not in NOT_IN_TESTSET}
    options.update(srl_horizon=decisions + 1, task_horizon=decisions + 1)  # one episode holds the whole path
    # the actions are checked here, on the host: a range check inside jit is a host callback, and JAX's persistent
    # cache keeps no program with one, so every process would compile this step again
    env, reset, step = _scripted_env(name, script.mode, options)
    policy = env.offers.testset.controller
    state = reset(jax.random.PRNGKey(seed))
    obs, acts, meas = [np.asarray(state.obs["pixels"])], [], [np.asarray(state.obs["ground_truth"])]
    for t in range(decisions):
        a = np.asarray(policy(np.asarray(state.obs["ground_truth"]), t), np.float32)
        check_range(a)
        state = step(state, jnp.asarray(a))
        if bool(state.done):
            raise RuntimeError(f"test-set trajectory of {name} ended early at decision {t + 1}")
        if float(state.info.get("bumped", 0.0)):
            raise RuntimeError(f"test-set trajectory of {name} bumped into a wall at decision {t + 1}")
        obs.append(np.asarray(state.obs["pixels"]))
        acts.append(a)
        meas.append(np.asarray(state.obs["ground_truth"]))
    return {"observations": np.stack(obs), "actions": np.stack(acts).astype(np.float32),
            "measures": np.stack(meas).astype(np.float32), "env": np.asarray(name), "seed": np.asarray(seed)}


_SCRIPTED: dict = {}  # (name, mode, options as JSON) -> (env, jitted reset, jitted step); the last 4 kept


def _scripted_env(name: str, mode: str, options: dict) -> tuple:
    """The env of a test-set script (built from ``options`` as given) and its jitted reset and step, built once per
    process: the probe set's rollouts (one file per seed) reuse them instead of tracing the env again for each."""
    key = (name, mode, json.dumps(options, sort_keys=True))
    if key not in _SCRIPTED:
        if len(_SCRIPTED) >= 4:
            _SCRIPTED.pop(next(iter(_SCRIPTED)))
        env = envs_mjx.make(name, mode=mode, check_actions=False, **options)
        _SCRIPTED[key] = (env, jax.jit(env.reset), jax.jit(env.step))
    return _SCRIPTED[key]


def load_or_make_testset(name: str, directory: str, options: dict | None = None,
                         seed: int = TESTSET_SEED) -> dict[str, np.ndarray]:
    """Loads ``directory/testset_{name}.npz`` (made and saved first if missing); another ``seed``: its
    ``_seed{seed}`` file."""
    options = {k: v for k, v in (options or {}).items() if k not in NOT_IN_TESTSET}
    tag = "" if not options else "_" + "_".join(f"{k}{v}" for k, v in sorted(options.items()))
    tag += "" if seed == TESTSET_SEED else f"_seed{seed}"
    path = os.path.join(directory, f"testset_{name}{tag}.npz")
    if not os.path.exists(path):
        os.makedirs(directory, exist_ok=True)
        # runs started together (reproduce.py --parallel, two test workers) share the directory: the first makes
        # the file under an exclusive lock, the others wait for it and load it
        with open(path + ".lock", "a") as lock:  # closing it releases the lock
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not os.path.exists(path):
                data = make_testset(name, options, seed=seed)
                tmp = f"{path}.{os.getpid()}.tmp.npz"
                np.savez_compressed(tmp, **data)
                os.replace(tmp, path)
    with np.load(path) as f:
        data = {k: f[k] for k in f.files}
    if str(data["env"]) != name or data["observations"].ndim != 4:
        raise ValueError(f"{path} is not a test set of {name!r} (env {data['env']}, observations "
                         f"{data['observations'].shape}); delete it to regenerate")
    return data


def load_or_make_probeset(name: str, directory: str, options: dict | None = None) -> dict[str, np.ndarray]:
    """The states the probes see: the test trajectory and, where the env's script starts from a random state
    (``env.offers.testset.probe_rollouts`` > 1: the pendulum's task-mode start), more trajectories of the script
    from the next seeds, each a test-set file of its own. Stacked: ``observations: uint8[R, N+1, C, H, W]``,
    ``actions: [R, N, A]``, ``measures: [R, N+1, D]``; ``env``."""
    sets = [load_or_make_testset(name, directory, options, seed=TESTSET_SEED + r)
            for r in range(envs_mjx.offers(name).testset.probe_rollouts)]
    out = {k: np.stack([d[k] for d in sets]) for k in ("observations", "actions", "measures")}
    return {**out, "env": sets[0]["env"]}


def jit_on_testset(fn: Callable, testset: dict, keys: tuple[str, ...] = ("observations", "actions")) -> Callable:
    """``jax.jit(fn)`` called as ``fn(*args, arrays)`` with the test set's ``keys`` as an argument: a closed-over
    array would be a constant of the program, which XLA constant-folds through at compile time."""
    return bind_testset(jax.jit(fn), testset, keys)


def bind_testset(jitted: Callable, testset: dict, keys: tuple[str, ...] = ("observations", "actions")) -> Callable:
    """``lambda *args: jitted(*args, arrays)``, the test set's ``keys`` as device arrays (see ``jit_on_testset``)."""
    arrays = {k: jnp.asarray(testset[k]) for k in keys}
    return lambda *args: jitted(*args, arrays)


def next_frame_error(nets, phi, omega, testset: dict, n_stack: int) -> jax.Array:
    """spec 3.9: one recurrent pass over the trajectory, s_0 = phi(o_0, 0, 0); the first transition only
    bootstraps (the original never feeds o_0 -> o_1 with its action); then for t >= 1
    s <- phi(o_t, s, a_t), err += sum_pixels (sigmoid(omega(s)) - o_{t+1})^2 / n_stack; mean over N - 1 transitions.
    Same units as the training loss. (The original draws the noise of s_0; here it is 0, for a deterministic score.)
    """
    obs = jnp.asarray(testset["observations"])
    acts = jnp.asarray(testset["actions"])
    o = xsrl.pixels_to_input(obs)  # [N+1, H, W, C]
    S = nets.gamma.out
    A = acts.shape[1]
    s0 = xsrl.phi_apply(nets, phi, o[:1], jnp.zeros((1, S)), jnp.zeros((1, A)))

    def body(s, t):
        s = xsrl.phi_apply(nets, phi, o[t][None], s, acts[t][None])
        pred = jax.nn.sigmoid(nets.omega.apply(omega, s))
        return s, jnp.sum((pred[0] - o[t + 1]) ** 2) / n_stack

    _, errs = jax.lax.scan(body, s0, jnp.arange(1, acts.shape[0]))
    return jnp.mean(errs)


# ---------------------------------------------------------------------------------------- probes (xsrl_jax.eval.probes)
def measure_names(testset: dict) -> list[str]:
    """The names of the test set's ground-truth components (indices where the env has none listed)."""
    k = testset["measures"].shape[-1]
    name = str(testset["env"])
    names = envs_mjx.offers(name).ground_truth if name in envs_mjx.names() else ()
    return list(names) if len(names) == k else [str(i) for i in range(k)]


def xsrl_states(nets, cfg, phi, obs: jax.Array, acts: jax.Array) -> jax.Array:
    """XSRL's recurrent state along a trajectory, as training and transfer run phi (spec 3.1, 6.3): s_0 =
    phi(o_0, 0, 0) (the reset without its noise; ``state_init='noise'``: s_0 = 0), s_{t+1} = phi(o_t, s_t, a_t).
    obs: uint8[N+1, C, H, W], acts: [N, A]. Returns float32[N+1, S], row t the state of the t-th observation."""
    o = xsrl.pixels_to_input(obs)
    A = acts.shape[1]
    alpha = nets.alpha.apply(phi["alpha"], o)  # one batch: alpha sees each observation once
    s0 = xsrl.reset_state(nets, dataclasses.replace(cfg, state_noise=0.0), phi, o[:1], jax.random.PRNGKey(0), A)

    def body(s, xs):
        a_t, alpha_t = xs
        s = xsrl.phi_apply(nets, phi, None, s, a_t[None], alpha_out=alpha_t[None])
        return s, s[0]

    _, states = jax.lax.scan(body, s0, (acts.astype(jnp.float32), alpha[:-1]))
    return jnp.concatenate([s0, states], 0)


def encoder_codes(encoder, params, obs: jax.Array) -> jax.Array:
    """A feed-forward encoder (RAE's, a random network) on each observation: uint8[N+1, C, H, W] -> [N+1, d]."""
    return encoder.apply(params, xsrl.pixels_to_input(obs))


@functools.lru_cache(maxsize=8)
def _xsrl_states_jit(cfg, spec) -> Callable:
    nets = xsrl.make_nets(cfg, spec)
    return jax.jit(lambda phi, obs, acts: xsrl_states(nets, cfg, phi, obs, acts))


@functools.lru_cache(maxsize=8)
def _codes_jit(encoder) -> Callable:
    return jax.jit(lambda params, obs: encoder_codes(encoder, params, obs))


def probe_codes(Z: np.ndarray, probeset: dict) -> dict:
    """:func:`xsrl_jax.eval.probes.probe` of codes ``Z[rollout, step, ...]`` against the probe set's ground truth, held out
    by rollout where it has several (by blocks of steps otherwise)."""
    R, n = probeset["measures"].shape[:2]
    G = probeset["measures"].reshape(R * n, -1)
    return probes.probe(np.asarray(Z).reshape(R * n, -1), G, measure_names(probeset),
                        rollout=np.repeat(np.arange(R), n))


def probe_xsrl(cfg, spec, phi, probeset: dict) -> dict:
    """:func:`xsrl_jax.eval.probes.probe` of XSRL's state (``phi`` of config ``cfg``, ``spec``) on a probe set
    (:func:`load_or_make_probeset`), phi run over each of its rollouts."""
    f = _xsrl_states_jit(cfg, spec)
    obs, acts = probeset["observations"], probeset["actions"]
    return probe_codes(np.stack([np.asarray(f(phi, jnp.asarray(o), jnp.asarray(a))) for o, a in zip(obs, acts)]),
                       probeset)


def probe_encoder(encoder, params, probeset: dict) -> dict:
    """:func:`xsrl_jax.eval.probes.probe` of a feed-forward encoder's code on a probe set."""
    f = _codes_jit(encoder)
    return probe_codes(np.stack([np.asarray(f(params, jnp.asarray(o))) for o in probeset["observations"]]), probeset)


def probeset_of(cfg: dict, name: str, options: dict) -> dict:
    """The probe set of test set ``name`` in the run config's ``testset_dir``."""
    return load_or_make_probeset(name, cfg.get("testset_dir", "runs/testsets"), options)


def epoch_probes(cfg: dict, epoch: int, xcfg, spec, phi, name: str, options: dict) -> dict[str, float]:
    """The trainer's per-epoch probe of XSRL's state on the probe set of test set ``name`` (``probe/r2``,
    ``probe/gtc``, ``probe/knn_mse``, ``probe/r2/<component>``, ``probe/gtc/<component>``) every
    ``cfg['probe_every']`` epochs (0: never)."""
    every = int(cfg.get("probe_every", 1) or 0)
    if not every or epoch % every:
        return {}
    return probes.scalars(probe_xsrl(xcfg, spec, phi, probeset_of(cfg, name, options)))


def epoch_probes_encoder(cfg: dict, epoch: int, encoder, params, name: str, options: dict) -> dict[str, float]:
    """As :func:`epoch_probes` for a feed-forward encoder (RAE)."""
    every = int(cfg.get("probe_every", 1) or 0)
    if not every or epoch % every:
        return {}
    return probes.scalars(probe_encoder(encoder, params, probeset_of(cfg, name, options)))


