"""Parity of the MJX pendulum and cheetah against the PyBullet originals (``envs_bullet.torque``).

    python scripts/parity_torque.py --env pendulum    # writes runs/parity/parity_pendulum.{json,png}
    python scripts/parity_torque.py --env cheetah     # writes runs/parity/parity_cheetah.{json,png}

(``--out docs/parity`` refreshes the committed report.)

Both engines read the same MJCF file (``envs_mjx/assets/NAME.xml``). The script

1. compares the two engines' reading of the model (``envs_bullet.model_parity.model_parity``: masses, inertias, joints,
   geoms, actuators, camera; must agree to 1e-6);
2. runs the same action sequences from the same initial state (srl mode: pendulum hinge 3.1415, cheetah at its
   MJCF pose) in both: ``zero``, ``random`` (uniform in [-1, 1], seeded), ``sinusoid`` (pendulum 0.3 cos(2 pi t/20),
   which keeps the cart off its limits; cheetah the anti-phase gait of ``envs_mjx.cheetah.gait``) and,
   for the pendulum, ``swingup`` (the energy-pumping controller ``envs_mjx.pendulum.swingup_controller`` run closed
   loop on MJX; its actions are replayed in PyBullet; its closed-loop return on each engine is reported too);
3. reports per horizon (1, 10, 50, 250 decisions, over decisions 1..h): state RMSE (qpos, qvel), reward agreement
   (mean abs difference, Pearson correlation), each engine's return (and the cheetah's score, its accumulated
   progress), image agreement (PSNR of the 64x64 observation stacks pooled over the decisions; silhouette IoU at
   96x96 of our renderer's geom-id mask against PyBullet's segmentation mask, after each decision);
4. separates the causes: ``pairs`` holds ``mjx`` (the shipped env, ``envs_mjx.make(name)``: for the pendulum
   PyBullet's link damping and hard joint limits, for the cheetah PyBullet's link damping with MuJoCo's contacts and
   soft limits and the original's readout, ``envs_mjx.physics``), ``mjx_damped`` (plain + the link damping only),
   ``mjx_plain`` (plain MuJoCo, the old default: ``link_damping=0, joint_limits='mujoco'``, ...) and, for the
   cheetah, ``mjx_bullet`` (the shipped env with all three PyBullet-like physics options: damping, hard limits,
   hard contacts) against ``bullet`` (the original), and ``mjx_plain`` against ``bullet_undamped``
   (``link_damping=0``);
   ``renderer_same_state`` renders MJX's own states in PyBullet too (both renderers on the same state);
   ``bullet_nondeterminism`` repeats the sequences (random, sinusoid; the cheetah's zero too) ``--repeats`` times,
   each run in a process of its own, without ``deterministicOverlappingPairs`` (the original's setting: which
   trajectory it gives depends on the process) and reports their spread, the tolerance any
   contact-rich comparison has anyway; with >= 3 repeats, ``bullet_envelope`` says how often each MJX variant lies
   inside that ensemble's envelope against how often one PyBullet run lies inside the others'
   (``parity_ensemble.envelope``), ``bullet_ensemble_returns`` the returns against the ensemble's range, and
   ``rest_height`` (cheetah) the zero-action torso height of each variant against PyBullet's;
5. writes the JSON, the figure (side-by-side frames, trajectories of a few joints, state errors over time) and
   prints the README tables (``markdown``).

Runs on CPU in about 2 (pendulum) to 4 (cheetah, ``--repeats 24``: 6) minutes on 2 shared cores, most of it
compiling the MJX variants.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import functools
import json
import multiprocessing
import os
import platform
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import tempfile  # noqa: E402,I001

import jax  # noqa: E402

# reruns reuse the compiled programs (the same cache directory as the tests)
jax.config.update("jax_compilation_cache_dir", os.environ.get(
    "JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "xsrl_jax_xla_cache")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs_mjx  # noqa: E402
import parity_ensemble  # noqa: E402  (scripts/, beside this file)
from envs_bullet import model_parity, torque  # noqa: E402
from envs_mjx.cheetah import ALIVE_Z  # noqa: E402
from envs_mjx.cheetah import gait as cheetah_gait  # noqa: E402
from envs_mjx.pendulum import swingup_controller  # noqa: E402


@functools.cache
def pendulum_swingup():
    """The pendulum test set's controller, built on first use (the ensemble's spawned processes import this file)."""
    return swingup_controller(envs_mjx.make("pendulum").mj_model)


VARIANTS = {
    "mjx": "the shipped MJX env (envs_mjx.make(name)): pendulum with PyBullet's link damping and hard limits, "
           "cheetah with PyBullet's link damping, MuJoCo's contacts and soft limits and the original's readout "
           "(stale link poses, late progress)",
    "mjx_damped": "MJX with PyBullet's link damping only (the model file's soft limits and contacts)",
    "mjx_plain": "plain MuJoCo (the old default): no link damping, the file's soft limits and contacts",
    "mjx_bullet": "the shipped cheetah with all PyBullet-like physics options: link damping 0.04, hard joint limits, "
                  "hard contacts",
}
PLAIN = {"link_damping": 0.0, "joint_limits": "mujoco"}
CHEETAH_PLAIN = {"contacts": "mujoco", "stale_link_poses": False, "late_progress": False}
CHEETAH_BULLET = {"link_damping": 0.04, "joint_limits": "bullet", "contacts": "bullet"}
HORIZONS = (1, 10, 50, 250)
FIG_TIMES = (0, 10, 50, 100, 250)
RANDOM_SEED = 0


class MjxRunner:
    """A single-agent MJX env with jitted reset/step/render_full."""

    def __init__(self, name: str, mode: str = "srl", **options):
        self.name = name
        self.env = envs_mjx.make(name, mode=mode, **options)
        self._reset = jax.jit(self.env.reset)
        self._step = jax.jit(self.env.step)
        self._full = jax.jit(self.env.render_full)
        self.floor = mujoco.mj_name2id(self.env.mj_model, mujoco.mjtObj.mjOBJ_GEOM, "floor")

    def mask(self, data) -> tuple[np.ndarray, np.ndarray]:
        rgb, seg = self._full(data)
        seg = np.asarray(seg)
        return np.asarray(rgb), (seg >= 0) & (seg != self.floor)

    def run(self, actions=None, policy=None, steps: int = 250, key: int = 0) -> dict:
        """Runs ``actions`` [T, A] (or the closed-loop ``policy(gt, t)``) from reset; records every decision."""
        state = self._reset(jax.random.PRNGKey(key))
        rec = _Recorder()
        rec.add(state.pipeline_state.qpos, state.pipeline_state.qvel, state.obs, *self.mask(state.pipeline_state))
        n = steps if actions is None else len(actions)
        acts = []
        for t in range(n):
            a = np.asarray(actions[t] if actions is not None else policy(np.asarray(state.obs["ground_truth"]), t),
                           np.float32)
            state = self._step(state, jnp.asarray(a))
            acts.append(a)
            rec.add(state.pipeline_state.qpos, state.pipeline_state.qvel, state.obs, *self.mask(state.pipeline_state),
                    reward=float(state.reward), score=float(state.info["score"]))
        out = rec.arrays()
        out["actions"] = np.stack(acts)
        return out


class _Recorder:
    def __init__(self):
        self.qpos, self.qvel, self.pixels, self.gt, self.rgb96, self.mask = [], [], [], [], [], []
        self.reward, self.score = [], []

    def add(self, qpos, qvel, obs, rgb96, mask, reward=None, score=None):
        self.qpos.append(np.asarray(qpos, np.float64))
        self.qvel.append(np.asarray(qvel, np.float64))
        self.pixels.append(np.asarray(obs["pixels"]))
        self.gt.append(np.asarray(obs["ground_truth"], np.float64))
        self.rgb96.append(np.asarray(rgb96))
        self.mask.append(np.asarray(mask))
        if reward is not None:
            self.reward.append(reward)
            self.score.append(score)

    def arrays(self) -> dict:
        return {k: np.stack(v) if v else np.zeros(0) for k, v in vars(self).items()}


def run_bullet(env: torque.TorqueBulletEnv, actions=None, policy=None, steps: int = 250,
               qpos0=None, qvel0=None) -> dict:
    """Same as ``MjxRunner.run`` on the PyBullet env (frames and masks only if it renders)."""
    obs = env.reset()
    if qpos0 is not None:
        obs = env.set_state(qpos0, qvel0)
    rec = _Recorder()
    full = env.render_full if env.render_enabled else (lambda: (None, None))
    rec.add(*env.get_state(), obs, *full())
    n = steps if actions is None else len(actions)
    acts = []
    for t in range(n):
        a = np.asarray(actions[t] if actions is not None else policy(obs["ground_truth"], t), np.float32)
        obs, r, _, info = env.step(a)
        acts.append(a)
        rec.add(*env.get_state(), obs, *full(), reward=r, score=info["score"])
    out = rec.arrays()
    out["actions"] = np.stack(acts)
    return out


# ------------------------------------------------------------------------------------------------------- metrics
def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def psnr(a: np.ndarray, b: np.ndarray) -> float | None:
    mse = np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)
    return None if mse == 0 else float(10 * np.log10(255.0**2 / mse))


def _corr(a: np.ndarray, b: np.ndarray) -> float | None:
    if len(a) < 3 or np.std(a) < 1e-12 or np.std(b) < 1e-12:
        return None
    return float(np.corrcoef(a, b)[0, 1])


def compare(a: dict, b: dict, horizons=HORIZONS, images: bool = True) -> dict:
    """Per horizon h, over decisions 1..h: state RMSE, reward agreement, returns, image agreement."""
    out = {}
    for h in horizons:
        s = slice(1, h + 1)
        dq, dv = a["qpos"][s] - b["qpos"][s], a["qvel"][s] - b["qvel"][s]
        ra, rb = a["reward"][:h], b["reward"][:h]
        m = {
            "qpos_rmse": float(np.sqrt(np.mean(dq**2))),
            "qvel_rmse": float(np.sqrt(np.mean(dv**2))),
            "qpos_max_abs_err": float(np.abs(dq).max()),
            "qpos_rmse_per_joint": np.sqrt(np.mean(dq**2, 0)).tolist(),
            "reward_mean_abs_diff": float(np.mean(np.abs(ra - rb))),
            "reward_corr": _corr(ra, rb),
            "return_a": float(ra.sum()),
            "return_b": float(rb.sum()),
            "score_a": float(a["score"][h - 1]),
            "score_b": float(b["score"][h - 1]),
        }
        if images and a["mask"].ndim == 3 and b["mask"].ndim == 3:
            m["pixels_psnr"] = psnr(a["pixels"][s], b["pixels"][s])
            m["silhouette_iou_96"] = float(np.mean([iou(x, y) for x, y in zip(a["mask"][s], b["mask"][s])]))
        out[str(h)] = m
    return out


def renderer_only(name: str, run: dict, every: int = 10) -> dict:
    """MJX's states rendered by PyBullet too: the renderers compared on the same state."""
    env = torque.TorqueBulletEnv(name)
    env.reset()
    ious, mses = [], []
    for t in range(0, len(run["qpos"]), every):
        obs = env.set_state(run["qpos"][t], run["qvel"][t])
        _, mask = env.render_full()
        ious.append(iou(mask, run["mask"][t]))
        mses.append(np.mean((obs["pixels"][6:].astype(np.float64) - run["pixels"][t][6:].astype(np.float64)) ** 2))
    env.close()
    return {"states": len(ious), "silhouette_iou_96_mean": float(np.mean(ious)),
            "silhouette_iou_96_min": float(np.min(ious)),
            "pixels_psnr": float(10 * np.log10(255.0**2 / np.mean(mses))), "initial_iou_96": ious[0]}


def nondeterminism(name: str, sequences: dict[str, np.ndarray], references: dict[str, dict], repeats: int,
                   horizons=HORIZONS) -> tuple[dict, dict[str, list[dict]]]:
    """The original's set-up (no deterministicOverlappingPairs) repeated, each run in a process of its own (which
    trajectory that set-up gives depends on the process; repeats in one process mostly repeat one), against the
    deterministic runs ``references`` (sequence name -> run): the spread the original itself has (spec 13). Also
    checks that the deterministic set-up repeats exactly. Returns the report and the runs per sequence."""
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(len(os.sched_getaffinity(0)), mp_context=ctx,
                                                max_tasks_per_child=1) as pool:
        runs = list(pool.map(_nondeterministic_runs, [name] * repeats, [sequences] * repeats))
    ensembles = {seq: [r[seq] for r in runs] for seq in sequences}
    report = {seq: _spread(name, sequences[seq], references[seq], ensembles[seq], horizons) for seq in sequences}
    return report, ensembles


def _nondeterministic_runs(name: str, sequences: dict[str, np.ndarray]) -> dict[str, dict]:
    """One process's runs of the original's set-up, one per action sequence, each from a reset."""
    env = torque.TorqueBulletEnv(name, render=False, deterministic=False)
    out = {seq: run_bullet(env, actions) for seq, actions in sequences.items()}
    env.close()
    return out


def _spread(name: str, actions: np.ndarray, reference: dict, runs: list[dict], horizons) -> dict:
    repeats = len(runs)
    again = torque.TorqueBulletEnv(name, render=False)
    det = run_bullet(again, actions)
    again.close()
    out = {"repeats": repeats,
           "deterministic_repeat_max_abs_diff": float(np.abs(det["qpos"] - reference["qpos"]).max()),
           "distinct_nondeterministic_trajectories": len({r["qpos"][-1].round(9).tobytes() for r in runs})}
    for h in horizons:
        s = slice(1, h + 1)
        rm = [float(np.sqrt(np.mean((r["qpos"][s] - reference["qpos"][s]) ** 2))) for r in runs]
        ret = [float(r["reward"][:h].sum()) for r in runs]
        out[str(h)] = {"qpos_rmse_vs_deterministic_max": max(rm), "return_deterministic": float(
            reference["reward"][:h].sum()), "return_nondeterministic_min": min(ret),
            "return_nondeterministic_max": max(ret)}
    return out


# ----------------------------------------------------------------------------------------------------- sequences
def sequences(name: str, action_size: int, steps: int) -> dict[str, np.ndarray]:
    t = np.arange(steps)
    seqs = {"zero": np.zeros((steps, action_size), np.float32),
            "random": np.random.RandomState(RANDOM_SEED).uniform(-1, 1, (steps, action_size)).astype(np.float32)}
    if name == "pendulum":
        seqs["sinusoid"] = (0.3 * np.cos(2 * np.pi * t / 20))[:, None].astype(np.float32)
    else:
        seqs["sinusoid"] = np.stack([cheetah_gait(None, int(k)) for k in t]).astype(np.float32)
    return seqs


# -------------------------------------------------------------------------------------------------------- figure
def figure(name: str, path: str, seq: str, runs: dict) -> None:
    """Frames of both engines at a few decisions; trajectories of a few joints; the state error over time (for
    ``seq``, every pair; and the shipped MJX env against PyBullet for every sequence)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = runs[seq]
    a, b = r["mjx"], r["bullet"]
    times = [t for t in FIG_TIMES if t < len(a["qpos"])]
    joints = {"pendulum": [("slider x (m)", 0), ("hinge theta (rad)", 1)],
              "cheetah": [("rootx (m)", 0), ("rootz (m)", 1), ("rooty (rad)", 2), ("bthigh (rad)", 3)]}[name]
    fig = plt.figure(figsize=(max(2.1 * len(times), 2.6 * (len(joints) + 2)), 7.6))
    outer = fig.add_gridspec(2, 1, height_ratios=[2.0, 1.3])
    top = outer[0].subgridspec(2, len(times))
    bottom = outer[1].subgridspec(1, len(joints) + 2)
    for i, t in enumerate(times):
        for row, (run, label) in enumerate(((a, "MJX (ours)"), (b, "PyBullet (original)"))):
            ax = fig.add_subplot(top[row, i])
            ax.imshow(run["pixels"][t][6:9].transpose(1, 2, 0))
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_ylabel(label, fontsize=9)
            if row == 0:
                ax.set_title(f"decision {t}", fontsize=9)
    tt = np.arange(len(a["qpos"])) * torque.PHYSICS_DT * 4
    styles = [("mjx", "-", "MJX"), ("bullet", "--", "PyBullet"), ("mjx_plain", ":", "MJX plain")]
    styles += [("mjx_bullet", "-.", "MJX bullet options")] if "mjx_bullet" in r else []
    for k, (label, j) in enumerate(joints):
        ax = fig.add_subplot(bottom[0, k])
        for key, ls, lab in styles:
            ax.plot(tt, r[key]["qpos"][:, j], ls, label=lab, lw=1.1)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("time (s)", fontsize=8)
        ax.tick_params(labelsize=7)
        if k == 0:
            ax.legend(fontsize=6)
    ax = fig.add_subplot(bottom[0, len(joints)])
    lines = [(("mjx", "bullet"), "MJX vs PyBullet"), (("mjx_damped", "bullet"), "MJX damping only vs PyBullet"),
             (("mjx_plain", "bullet"), "MJX plain vs PyBullet"),
             (("mjx_plain", "bullet_undamped"), "MJX plain vs PyBullet undamped")]
    if "mjx_bullet" in r:
        lines.append((("mjx_bullet", "bullet"), "MJX bullet options vs PyBullet"))
    if "bullet_nondeterministic" in r:
        lines.append((("bullet_nondeterministic", "bullet"), "PyBullet non-det. vs det."))
    for (x, y), lab in lines:
        err = np.linalg.norm(r[x]["qpos"] - r[y]["qpos"], axis=1)
        ax.semilogy(tt[1:], np.maximum(err[1:], 1e-9), lw=1.0, label=lab)
    ax.set_title(f"|qpos error|, '{seq}'", fontsize=9)
    ax.set_xlabel("time (s)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=6)
    ax = fig.add_subplot(bottom[0, len(joints) + 1], sharey=ax)
    for name_seq, rs in runs.items():
        err = np.linalg.norm(rs["mjx"]["qpos"] - rs["bullet"]["qpos"], axis=1)
        ax.semilogy(tt[1:len(err)], np.maximum(err[1:], 1e-9), lw=1.0, label=name_seq)
    ax.set_title("|qpos error|, MJX (shipped)", fontsize=9)
    ax.set_xlabel("time (s)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=6)
    fig.suptitle(f"{name}: sequence '{seq}', same initial state and actions in both engines", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------------- main
def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", required=True, choices=torque.names())
    ap.add_argument("--out", default=os.path.join("runs", "parity"),
                    help="output directory: parity_ENV.json and parity_ENV.png (docs/parity holds the committed ones)")
    ap.add_argument("--steps", type=int, default=max(HORIZONS), help="decisions per sequence")
    ap.add_argument("--repeats", type=int, default=4, help="non-deterministic PyBullet repeats (0: skip)")
    args = ap.parse_args(argv)
    name, steps = args.env, args.steps
    horizons = tuple(h for h in HORIZONS if h <= steps)
    t_start = time.time()
    report: dict = {"env": name, "steps": steps, "horizons": list(horizons), "physics_dt": torque.PHYSICS_DT,
                    "decision_dt": torque.PHYSICS_DT * 4, "bullet_link_damping": torque.BULLET_LINK_DAMPING,
                    "versions": {"python": platform.python_version(), "jax": jax.__version__,
                                 "mujoco": mujoco.__version__, "pybullet": _pybullet_version()}}
    timings: dict[str, float] = {}
    tick = time.time()

    def lap(key):
        nonlocal tick
        now = time.time()
        timings[key] = round(timings.get(key, 0.0) + now - tick, 1)
        tick = now

    report["model_parity"] = model_parity.model_parity(name)
    lap("model_parity")

    plain = {**PLAIN, **(CHEETAH_PLAIN if name == "cheetah" else {})}
    variants = {"mjx": {}, "mjx_damped": {**plain, "link_damping": torque.BULLET_LINK_DAMPING}, "mjx_plain": plain}
    if name == "cheetah":
        variants["mjx_bullet"] = CHEETAH_BULLET
    report["variants"] = {k: {**v, "description": VARIANTS[k]} for k, v in variants.items()}
    runners = {k: MjxRunner(name, **v) for k, v in variants.items()}
    for k, runner in runners.items():  # compile
        runner.run(np.zeros((1, runner.env.action_size), np.float32))
        lap(f"compile_{k}")
    mj = runners["mjx"]
    bullet = torque.TorqueBulletEnv(name)
    bullet_undamped = torque.TorqueBulletEnv(name, render=False, link_damping=0.0, stale_link_poses=False,
                                             late_progress=False)
    bullet.reset()
    data0 = jax.jit(mj.env.reset)(jax.random.PRNGKey(0)).pipeline_state
    report["initial_state_max_abs_diff"] = float(np.abs(
        np.concatenate(bullet.get_state()) - np.concatenate([np.asarray(data0.qpos), np.asarray(data0.qvel)])).max())
    seqs = sequences(name, mj.env.action_size, steps)
    runs: dict[str, dict] = {}
    if name == "pendulum":
        closed = mj.run(policy=pendulum_swingup(), steps=steps)
        seqs["swingup"] = closed["actions"]
        runs["swingup"] = {"mjx": closed}
        closed_bullet = run_bullet(bullet, policy=pendulum_swingup(), steps=steps)
        report["swingup_closed_loop"] = {
            "return_mjx": float(closed["reward"].sum()), "return_bullet": float(closed_bullet["reward"].sum()),
            "upright_fraction_mjx": float(np.mean(np.cos(closed["qpos"][1:, 1]) > 0.9)),
            "upright_fraction_bullet": float(np.mean(np.cos(closed_bullet["qpos"][1:, 1]) > 0.9))}
    pairs: dict = {f"{k}_vs_bullet": {} for k in variants}
    pairs["mjx_plain_vs_bullet_undamped"] = {}
    report["renderer_same_state"] = {}
    for seq, actions in seqs.items():
        r = runs.setdefault(seq, {})
        for k, runner in runners.items():
            if k not in r:
                r[k] = runner.run(actions)
            lap(f"run_{k}")
        r["bullet"] = run_bullet(bullet, actions)
        r["bullet_undamped"] = run_bullet(bullet_undamped, actions)
        lap("run_bullet")
        for k in variants:
            pairs[f"{k}_vs_bullet"][seq] = compare(r[k], r["bullet"], horizons)
        pairs["mjx_plain_vs_bullet_undamped"][seq] = compare(r["mjx_plain"], r["bullet_undamped"], horizons,
                                                              images=False)
        report["renderer_same_state"][seq] = renderer_only(name, r["mjx"])
        lap("renderer_same_state")
        print(f"{name} {seq}: qpos RMSE " + ", ".join(
            f"h={h}: " + "/".join(f"{pairs[f'{k}_vs_bullet'][seq][str(h)]['qpos_rmse']:.1e}" for k in variants)
            for h in horizons) + f" ({'/'.join(variants)})", flush=True)
    report["pairs"] = pairs
    if name == "pendulum":
        report["slider_limit_reached"] = {seq: bool(np.abs(r["bullet"]["qpos"][:, 0]).max() > 0.999)
                                          for seq, r in runs.items()}
    if args.repeats > 0:
        chosen = (("zero",) if name == "cheetah" else ()) + ("random", "sinusoid")
        report["bullet_nondeterminism"], ensembles = nondeterminism(
            name, {seq: seqs[seq] for seq in chosen}, {seq: runs[seq]["bullet"] for seq in chosen}, args.repeats,
            horizons)
        for seq in chosen:
            runs[seq]["bullet_nondeterministic"] = ensembles[seq][0]
        lap("bullet_nondeterminism")
        if args.repeats >= 3:
            report["bullet_envelope"] = {seq: parity_ensemble.envelope(
                np.stack([e["qpos"] for e in ens]), {k: runs[seq][k]["qpos"] for k in variants}, horizons)
                for seq, ens in ensembles.items()}
            report["bullet_ensemble_returns"] = {seq: parity_ensemble.returns(
                np.stack([e["reward"] for e in ens]), {"bullet_deterministic": runs[seq]["bullet"]["reward"],
                                                       **{k: runs[seq][k]["reward"] for k in variants}}, horizons)
                for seq, ens in ensembles.items()}
    if name == "cheetah":
        mjm = mj.env.mj_model
        torso_z0 = float(mjm.body_pos[mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_BODY, "torso")][2])
        report["rest_height"] = parity_ensemble.rest_height(torso_z0, runs["zero"]["bullet"]["qpos"],
                                                            {k: runs["zero"][k]["qpos"] for k in variants},
                                                            ALIVE_Z[0])
    fig_seq = "swingup" if name == "pendulum" else "sinusoid"
    os.makedirs(args.out, exist_ok=True)
    json_path = os.path.join(args.out, f"parity_{name}.json")
    fig_path = os.path.join(args.out, f"parity_{name}.png")
    figure(name, fig_path, fig_seq, runs)
    report["figure"] = os.path.basename(fig_path)
    lap("figure")
    report["timings_s"] = timings
    report["wall_s"] = round(time.time() - t_start, 1)
    with open(json_path, "w") as f:
        json.dump(report, f, indent=1)
    print(markdown(report))
    print(f"wrote {json_path} and {fig_path} in {report['wall_s']} s")
    return report


def markdown(report: dict) -> str:
    """The README table of a report: per sequence and horizon, the shipped MJX env against the original, with plain
    MuJoCo's (the old default) state RMSE beside it."""
    rows = ["| sequence | h | qpos RMSE | qvel RMSE | reward MAD | reward corr | return MJX / PyBullet | PSNR (dB) "
            "| IoU 96 | qpos RMSE, plain MuJoCo |", "|---|---|---|---|---|---|---|---|---|---|"]
    main, aligned = report["pairs"]["mjx_vs_bullet"], report["pairs"]["mjx_plain_vs_bullet"]
    for seq, per_h in main.items():
        for h, m in per_h.items():
            corr = "-" if m["reward_corr"] is None else f"{m['reward_corr']:.3f}"
            rows.append(f"| {seq} | {h} | {m['qpos_rmse']:.1e} | {m['qvel_rmse']:.1e} | "
                        f"{m['reward_mean_abs_diff']:.1e} | {corr} | {m['return_a']:.1f} / {m['return_b']:.1f} | "
                        f"{m['pixels_psnr']:.1f} | {m['silhouette_iou_96']:.3f} | {aligned[seq][h]['qpos_rmse']:.1e} |")
    rows += ["", "| same state, both renderers | IoU 96 mean (min) | PSNR 64 (dB) |", "|---|---|---|"]
    for seq, m in report["renderer_same_state"].items():
        rows.append(f"| {seq} ({m['states']} states) | {m['silhouette_iou_96_mean']:.3f} "
                    f"({m['silhouette_iou_96_min']:.3f}) | {m['pixels_psnr']:.1f} |")
    nd = report.get("bullet_nondeterminism")
    if nd:
        rows += ["", "| PyBullet without deterministicOverlappingPairs | h | qpos RMSE vs deterministic (max) "
                 "| return deterministic / non-det. range |", "|---|---|---|---|"]
        for seq, per in nd.items():
            for h in report["horizons"]:
                m = per[str(h)]
                rows.append(f"| {seq} ({per['repeats']} runs, {per['distinct_nondeterministic_trajectories']} "
                            f"distinct) | {h} | {m['qpos_rmse_vs_deterministic_max']:.1e} | "
                            f"{m['return_deterministic']:.1f} / {m['return_nondeterministic_min']:.1f} .. "
                            f"{m['return_nondeterministic_max']:.1f} |")
    return "\n".join(rows + parity_ensemble.markdown(report))


def _pybullet_version() -> str:
    try:
        from importlib.metadata import version

        return version("pybullet")
    except Exception:  # noqa: BLE001
        return "unknown"


if __name__ == "__main__":
    main()
