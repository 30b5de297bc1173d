"""Test datasets and the next-frame prediction error (spec 3.9, 8).

    python -m xsrl_jax.evaluate run_dir=runs/pendulum_xsrl_s0 [epoch=N]

A test dataset is one scripted trajectory of ``N`` decisions (spec 8: the original's files are lost and no code
made them; they held ~400 physics steps = 100 decisions of a trained SAC policy): the pendulum swings up under an
energy-pumping controller from a task-mode start, the cheetah runs a sinusoidal gait from the srl start. Saved as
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
from envs_mjx.base import _check_range as check_range

TESTSET_DECISIONS = 100
TESTSET_SEED = 115  # spec 8: the original's seed_testDataset


def pendulum_swingup(gt: np.ndarray, t: int) -> np.ndarray:
    """Energy pumping: push the cart against theta_dot cos(theta) until the pole has the energy of the top."""
    x, xd, cos, sin, thd = gt
    m, inertia, lc, g = 5.018592, 0.2665395 + 5.018592 * 0.3**2, 0.3, 9.8  # pole of envs_mjx/assets/pendulum.xml
    energy = 0.5 * inertia * thd**2 + m * g * lc * (cos - 1.0)
    target = 2.0
    if t == 0:
        return np.ones(1, np.float32)
    a = -np.sign(thd * cos) * min(1.0, abs(target - energy)) * np.sign(target - energy) - 0.3 * x - 0.03 * xd
    return np.clip(np.array([a], np.float32), -1, 1)


def cheetah_gait(gt: np.ndarray, t: int) -> np.ndarray:
    """A sinusoidal gait: back and front legs in anti-phase, about 1.5 strides per second."""
    phase = 2 * np.pi * 0.1 * t
    offsets = np.array([0.0, 0.6, 1.2, np.pi, np.pi + 0.6, np.pi + 1.2])
    return (0.8 * np.sin(phase + offsets)).astype(np.float32)


MAZE_SPEED = 0.1  # |a| per axis of the expert path: 0.025 m per step, ~480 transitions through the U


def maze_expert(gt: np.ndarray, t: int) -> np.ndarray:
    """spec 8: the expert trajectory through the U from the fixed start, along the corridors' centre lines:
    west along the top corridor, south through the connector, east along the bottom corridor past the end line
    (spec 1.8); one axis at a time, |a| = 0.1, never near a wall."""
    x, y = gt[0], gt[1]
    if y > 3.7 and x > 0.76:
        return np.array([-MAZE_SPEED, 0.0], np.float32)
    if x < 0.8 and y > 0.76:
        return np.array([0.0, -MAZE_SPEED], np.float32)
    if x < 5.4:
        return np.array([MAZE_SPEED, 0.0], np.float32)
    return np.zeros(2, np.float32)


SCRIPTS: dict[str, tuple[str, Callable[[np.ndarray, int], np.ndarray]]] = {
    "pendulum": ("task", pendulum_swingup),
    "cheetah": ("srl", cheetah_gait),
    "maze": ("srl", maze_expert),
}
NOT_IN_TESTSET = ("srl_horizon", "srl_stagger", "task_horizon", "check_actions")  # env options that do not change
# what a test trajectory shows
DECISIONS = {"maze": 480}  # spec 8: the original's maze test set has >= 441 transitions


def make_testset(name: str, options: dict | None = None, decisions: int | None = None,
                 seed: int = TESTSET_SEED) -> dict[str, np.ndarray]:
    if name not in SCRIPTS:
        raise ValueError(f"no test-set script for env {name!r}; envs with one: {sorted(SCRIPTS)}")
    mode, policy = SCRIPTS[name]
    decisions = decisions or DECISIONS.get(name, TESTSET_DECISIONS)
    options = {k: v for k, v in (options or {}).items() if k not in NOT_IN_TESTSET}
    options.update(srl_horizon=decisions + 1, task_horizon=decisions + 1)  # one episode holds the whole path
    # the actions are checked here, on the host: a range check inside jit is a host callback, and JAX's persistent
    # cache keeps no program with one, so every process would compile this step again
    env = envs_mjx.make(name, mode=mode, check_actions=False, **options)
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
    from xsrl_jax import xsrl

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
    from xsrl_jax import train, xsrl
    from xsrl_jax.checkpoint import Checkpointer, template

    cfg_path = os.path.join(run_dir, "config.json")
    if not os.path.exists(cfg_path):
        raise FileNotFoundError(f"{run_dir} is not an XSRL run directory (no config.json)")
    with open(cfg_path) as f:
        cfg = json.load(f)
    xcfg = train.algo_config(cfg["algo"], int(cfg["num_envs"]))
    from xsrl_jax import host

    if cfg["env"]["name"] in host.HOST_ENVS:  # maze_bullet: no PyBullet env is started to evaluate its run
        hc = host.HostConfig()
        spec = xsrl.Spec(n_stack=hc.n_stack, action_dim=host.ACTION_SIZE, image_size=hc.image_size)
        target = host.carry_template(int(cfg["num_envs"]), xcfg, spec)
        ts_name, ts_options = host.testset_of(dict(cfg["env"].get("options") or {}))
    else:
        venv = train.make_env(cfg["env"], int(cfg["num_envs"]))
        spec = xsrl.Spec(n_stack=venv.config.n_stack, action_dim=venv.action_size, image_size=venv.config.image_size)
        target = template(lambda k: xsrl.init_carry(venv, xcfg, spec, k), jax.random.PRNGKey(0))
        ts_name, ts_options = cfg["env"]["name"], dict(cfg["env"].get("options") or {})
    ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"))
    carry, meta = ckpt.restore(target, step=epoch)
    testset = load_or_make_testset(ts_name, cfg.get("testset_dir", "runs/testsets"), ts_options)
    err = next_frame_error(xsrl.make_nets(xcfg, spec), carry.xsrl.phi, carry.xsrl.omega, testset, spec.n_stack)
    out = {"run_dir": run_dir, "epoch": int(meta["epoch"]), "test_next_frame_error": float(err),
           "transitions": int(testset["actions"].shape[0] - 1)}
    with open(os.path.join(run_dir, "eval.json"), "w") as f:
        json.dump(out, f, indent=1)
    return out


def main(argv: list[str] | None = None) -> None:
    from xsrl_jax.checkpoint import CheckpointError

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
