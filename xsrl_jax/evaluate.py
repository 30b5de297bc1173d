"""Test datasets and the next-frame prediction error (spec 3.9, 8).

    python -m xsrl_jax.evaluate run_dir=runs/pendulum_xsrl_s0 [epoch=N]

A test dataset is one scripted trajectory of ``N`` decisions (spec 8: the original's files are lost and no code
made them; they held ~400 physics steps = 100 decisions of a trained SAC policy), run by the controller the env
declares (``env.offers.testset``: its mode, length and controller, e.g. an energy-pumping swing-up). Saved as
``.npz`` with ``observations: uint8[N+1, 3*n_stack, 64, 64]`` (entry 0 = reset obs), ``actions: float32[N, A]`` and
``measures: float32[N+1, D]`` (ground truth), regenerated from a fixed seed when missing.
"""

from __future__ import annotations

import fcntl
import json
import os
import sys
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from envs_mjx.base import check_range
from xsrl_jax import runs, xsrl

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
    env = envs_mjx.make(name, mode=script.mode, check_actions=False, **options)
    policy = env.offers.testset.controller
    step = jax.jit(env.step)
    state = jax.jit(env.reset)(jax.random.PRNGKey(seed))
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


def load_or_make_testset(name: str, directory: str, options: dict | None = None) -> dict[str, np.ndarray]:
    """Loads ``directory/testset_{name}.npz`` (made and saved first if missing)."""
    options = {k: v for k, v in (options or {}).items() if k not in NOT_IN_TESTSET}
    tag = "" if not options else "_" + "_".join(f"{k}{v}" for k, v in sorted(options.items()))
    path = os.path.join(directory, f"testset_{name}{tag}.npz")
    if not os.path.exists(path):
        os.makedirs(directory, exist_ok=True)
        # runs started together (reproduce.py --parallel, two test workers) share the directory: the first makes
        # the file under an exclusive lock, the others wait for it and load it
        with open(path + ".lock", "a") as lock:  # closing it releases the lock
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not os.path.exists(path):
                data = make_testset(name, options)
                tmp = f"{path}.{os.getpid()}.tmp.npz"
                np.savez_compressed(tmp, **data)
                os.replace(tmp, path)
    with np.load(path) as f:
        data = {k: f[k] for k in f.files}
    if str(data["env"]) != name or data["observations"].ndim != 4:
        raise ValueError(f"{path} is not a test set of {name!r} (env {data['env']}, observations "
                         f"{data['observations'].shape}); delete it to regenerate")
    return data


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


def evaluate_run(run_dir: str, epoch: int | None = None) -> dict:
    """Restores a run's checkpoint and computes its test-set error."""
    run = runs.load_xsrl(run_dir, epoch)
    ts_name, ts_options = run.testset
    testset = load_or_make_testset(ts_name, run.config.get("testset_dir", "runs/testsets"), ts_options)
    err = next_frame_error(run.nets, run.carry.xsrl.phi, run.carry.xsrl.omega, testset, run.spec.n_stack)
    out = {"run_dir": run_dir, "epoch": run.epoch, "test_next_frame_error": float(err),
           "transitions": int(testset["actions"].shape[0] - 1)}
    runs.write_json(os.path.join(run_dir, "eval.json"), out)
    return out


def main(argv: list[str] | None = None) -> None:
    from envs_mjx import xla_flags
    from xsrl_jax.checkpoint import CheckpointError

    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    argv = sys.argv[1:] if argv is None else argv
    usage = "usage: python -m xsrl_jax.evaluate run_dir=DIR [epoch=N]"
    args = dict(a.split("=", 1) for a in argv if "=" in a)
    unknown = sorted(set(args) - {"run_dir", "epoch"}) + [a for a in argv if "=" not in a]
    if unknown or "run_dir" not in args:
        raise SystemExit(f"error: {usage}; got {argv}")
    if "epoch" in args and not args["epoch"].isdigit():
        raise SystemExit(f"error: epoch={args['epoch']!r} is not valid: epoch takes an integer >= 0 ({usage})")
    epoch = int(args["epoch"]) if "epoch" in args else None
    try:  # cli: one line, no traceback, for a missing run or checkpoint
        out = evaluate_run(args["run_dir"], epoch)
    except (FileNotFoundError, CheckpointError) as e:
        raise SystemExit(f"error: {' '.join(str(e).split())}") from None
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
