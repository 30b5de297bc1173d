"""The XSRL trainer behind ``python -m xsrl_jax.train env=cheetah algo=xsrl seed=0 [key=value ...]`` (Hydra; the
command is :mod:`xsrl_jax.cli.train`).

Config groups: ``env/`` (pendulum, cheetah), ``algo/`` (xsrl, xsrl_maxent, xsrl_random), ``preset/`` (quick).
Several seeds / variants as one population (one vmapped program per algo):
``python -m xsrl_jax.train seeds=[0,1,2] algos=[xsrl,xsrl_random]`` (:mod:`xsrl_jax.cli.population`); Hydra's multirun,
one run after another: ``python -m xsrl_jax.train -m seed=0,1,2``. A run directory holds the resolved config, the
TensorBoard events and ``metrics.jsonl``, reconstructions and policy videos, Orbax checkpoints (one per epoch) and
``summary.json``. ``resume=true`` continues a killed run bit-for-bit from its last checkpoint (``resume=auto``: or
starts it where there is none); refusals, Ctrl-C and the run's log: :mod:`xsrl_jax.cli.command`.

The epoch loop is :func:`xsrl_jax.training.runner.run`'s; this module supplies XSRL to it (:class:`XSRLAlgorithm`: the
jitted programs of a JAX env, cached per config, or the host env's epoch; the epoch's scalars; the maze's exploration
record; the discovery-policy video).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from typing import Any, Callable

import jax
import numpy as np

from xsrl_jax import rules
from xsrl_jax.config import PROGRAMS_KEPT
from xsrl_jax.algos import xsrl
from xsrl_jax.algos import xsrl_epoch
from xsrl_jax.errors import TrainingError
from xsrl_jax.eval import testsets
from xsrl_jax.training import host, parallel, runner, runs
from xsrl_jax.training.checkpoint import template
from xsrl_jax.training.runlog import RunLogger


# --------------------------------------------------------------------------------------------------------- run
@dataclasses.dataclass(frozen=True)
class Programs:
    """A JAX env and the jitted programs of a run on it: ``init(key) -> carry`` (two programs: ``learner``, the
    networks' parameters and optimiser states, the same for every config with these networks, and ``start``, the
    env reset and s_0), ``epoch(carry) -> (carry, logs)`` (one device, the carry donated) and ``error(phi, omega,
    testset arrays)`` (spec 3.9)."""

    venv: Any
    learner: Callable
    start: Callable
    epoch: Callable
    error: Callable
    testset: tuple[str, dict]  # (env name, options) of the test set
    max_devices: int | None = None  # any number: the agents split over them

    def init(self, key: jax.Array) -> xsrl_epoch.Carry:
        return self.start(*self.learner(key))

    def template(self, key: jax.Array) -> xsrl_epoch.Carry:
        """``init``'s carry as shapes, found by tracing (a restore target)."""
        return template(self.init, key)

    def meta(self) -> dict:
        return {}  # the whole env state is in the carry

    def restored(self, carry: xsrl_epoch.Carry, meta: dict, run_dir: str) -> None:
        pass

    def close(self) -> None:
        pass  # cached for the next run of this config




def programs(env_cfg: dict, xcfg: xsrl.XSRLConfig) -> Programs:
    """The env and jitted programs of a JAX-env config, built once per process: another run of the same env and algo
    config (another seed, a resume, the next job of a Hydra multirun or of ``scripts/figure6.py``, the next test)
    reuses their traces and compiled code; tracing them again costs tens of seconds on a CPU (MJX's physics alone
    several). The seed is an argument of ``init``, not part of the key. The last ``PROGRAMS_KEPT`` configs are kept."""
    return _programs(json.dumps(env_cfg, sort_keys=True, default=str), xcfg)


@functools.lru_cache(maxsize=PROGRAMS_KEPT)
def _programs(env_json: str, xcfg: xsrl.XSRLConfig) -> Programs:
    env_cfg = json.loads(env_json)
    if runs.on_host(env_cfg["name"]):
        raise ValueError(f"env {env_cfg['name']!r} steps on the host: it has no jitted programs")
    venv = runs.make_env(env_cfg, xcfg.num_envs)
    spec = runs.spec_of(venv)
    nets = xsrl.make_nets(xcfg, spec)
    return Programs(
        venv=venv,
        learner=jax.jit(lambda k: xsrl_epoch.init_learner(xcfg, spec, k)),
        start=jax.jit(lambda st, keys: xsrl_epoch.start_carry(venv, xcfg, spec, st, keys)),
        epoch=jax.jit(xsrl_epoch.make_epoch(venv, xcfg, spec), donate_argnums=0),
        error=jax.jit(lambda phi, omega, ts: testsets.next_frame_error(nets, phi, omega, ts, spec.n_stack)),
        testset=(env_cfg["name"], dict(env_cfg.get("options") or {})))


def programs_for(env_cfg: dict, xcfg: xsrl.XSRLConfig, seed: int):
    """A run's programs: a JAX env's (:func:`programs`, cached) or a host env's (``xsrl_jax.training.host.programs``, its
    envs started for this seed); the trainer uses either through the same interface."""
    if runs.on_host(env_cfg["name"]):
        return host.programs(env_cfg, xcfg, seed)
    return programs(env_cfg, xcfg)


def run(cfg: dict) -> dict:
    """Trains from a plain config dict (the resolved Hydra config); returns the summary."""
    runner.setup(cfg)
    rules.validate(cfg, None, rules.RULES["train"])  # types and ranges (ConfigError)
    num_envs = int(cfg["num_envs"])
    xcfg = runs.algo_config(cfg["algo"], num_envs)  # before any compile: bad keys fail here
    progs = programs_for(cfg["env"], xcfg, int(cfg["seed"]))
    try:
        fingerprint = {"env": cfg["env"], "algo": cfg["algo"], "num_envs": num_envs, "seed": int(cfg["seed"])}
        run_dir = runner.RunDir(cfg, fingerprint, TrainingError)  # a refusal leaves the run dir as it was
        try:
            algo = XSRLAlgorithm(cfg, xcfg, progs)
        except BaseException:
            run_dir.close()
            raise
        return runner.run(cfg, algo, run_dir)
    finally:
        progs.close()


class XSRLAlgorithm(runner.Algorithm):
    """XSRL for the runner, on any env's programs (:class:`Programs` of a JAX env, on one or several devices, or
    ``xsrl_jax.training.host.HostPrograms``: the same interface): the epoch's scalars, the maze's exploration record, the
    discovery-policy video."""

    error = TrainingError
    loss_name = "next-frame loss"
    loss_key = "train/loss_next_obs"
    eval_name = "next_frame_error"

    def __init__(self, cfg: dict, xcfg: xsrl.XSRLConfig, progs):
        self.cfg, self.xcfg, self.progs, self.venv = cfg, xcfg, progs, progs.venv
        self.num_envs = xcfg.num_envs
        self.steps_per_epoch = xcfg.epoch_steps
        self.spec = runs.spec_of(progs.venv)
        self._device_programs(progs)
        ts_name, ts_options = progs.testset
        testset = testsets.load_or_make_testset(ts_name, cfg.get("testset_dir", "runs/testsets"), ts_options)
        self._error = testsets.bind_testset(progs.error, testset)
        self._testset_of = (ts_name, ts_options)
        self.end_detection = None  # envs with an exploration map: when an agent first crossed its end line (Figure 6)

    def _device_programs(self, progs: Programs) -> None:
        """A JAX env's init and epoch; with several devices the carry is split over them (agents) and the epoch
        all-reduces the gradients inside."""
        num_envs = self.xcfg.num_envs
        if progs.max_devices is not None and str(self.cfg.get("devices", 1)) != str(progs.max_devices):
            raise ValueError(f"devices={self.cfg.get('devices')}: env {self.cfg['env']['name']!r} runs on "
                             f"{progs.max_devices} device(s)")
        devices = parallel.resolve_devices(self.cfg.get("devices", 1), num_envs)
        self.epoch = progs.epoch
        if len(devices) == 1:
            self.init = progs.init
            self.template = progs.template
            return
        mesh = parallel.make_mesh(devices)

        def sharded(carry):
            carry = parallel.shard(carry, mesh, num_envs)
            self.epoch = parallel.jit_epoch(xsrl_epoch.make_epoch(self.venv, self.xcfg, self.spec), carry, mesh, num_envs)
            return carry

        self.init = lambda key: sharded(progs.init(key))
        self.template = lambda key: sharded(template(progs.init, key))

    def evaluate(self, carry) -> float:
        return self._error(carry.xsrl.phi, carry.xsrl.omega)

    def losses(self, logs: dict) -> np.ndarray:
        return logs["steps"]["loss_next_obs"]

    def probes(self, carry, epoch: int) -> dict[str, float]:
        return testsets.epoch_probes(self.cfg, epoch, self.xcfg, self.spec, carry.xsrl.phi, *self._testset_of)

    def metrics(self, carry, logs: dict) -> dict[str, float]:
        return _epoch_scalars(logs, self.xcfg)

    def restored(self, carry, meta: dict) -> None:
        self.end_detection = meta.get("end_detection")
        self.progs.restored(carry, meta, self.cfg["run_dir"])

    def after_epoch(self, run: runner.RunDir, carry, logs: dict, epoch: int, step: int) -> None:
        cfg, xcfg = self.cfg, self.xcfg
        if "explore/end_reached" in logs["steps"]:
            self.end_detection = _explore(run.logger, run.path, logs, epoch, step, self.steps_per_epoch, xcfg,
                                          self.end_detection, int(cfg.get("visit_every", 1)),
                                          self.venv.offers.exploration)
            scalars_end = {"explore/end_reached": float(self.end_detection is not None)}
            if self.end_detection is not None:
                scalars_end["explore/end_steps"] = float(self.end_detection["gradients"])
            run.logger.scalars(step, scalars_end)
        if cfg.get("video_every", 0) and epoch % int(cfg["video_every"]) == 0 and xcfg.uses_policy:
            if run.progress is not None:
                run.progress.status("video")
            run.logger.video(step, "discovery_policy", _policy_video(self.venv, carry, xcfg, self.spec,
                                                                     int(cfg.get("video_steps", 100))))

    def reconstruction(self, carry) -> np.ndarray:
        return _reconstruction(carry, self.xcfg, self.spec)

    def meta(self) -> dict:
        return {"end_detection": self.end_detection, **self.progs.meta()}

    def stop_reason(self) -> str | None:
        if self.end_detection is not None and self.cfg.get("stop_at_end", False):
            return "end_reached"  # the original's --evalExplor: stop once an agent got there
        return None

    def summary(self) -> dict:
        return {"end_detection": self.end_detection} if self.venv.offers.exploration is not None else {}


def _explore(logger: RunLogger, run_dir: str, logs: dict, epoch: int, step: int, steps_per_epoch: int,
             xcfg: xsrl.XSRLConfig, end_detection: dict | None, visit_every: int, exploration) -> dict | None:
    """The exploration record: the first training step at which any agent crossed the env's end line
    (spec 1.8, ``end_detection.json`` as the original's endDetection.json) and the map of visited positions."""
    reached = np.asarray(logs["steps"]["explore/end_reached"])
    if end_detection is None and reached.any():
        first = (epoch - 1) * steps_per_epoch + int(np.argmax(reached)) + 1
        end_detection = {"gradients": first, "epochs": epoch, "steps": first * xcfg.num_envs,
                         "pi_gradients": first // xcfg.pi_update}
        with open(os.path.join(run_dir, "end_detection.json"), "w") as f:
            json.dump(end_detection, f, indent=1)
    if visit_every and epoch % visit_every == 0:
        visits = np.asarray(logs["epoch"]["visits"])
        os.makedirs(os.path.join(run_dir, "visits"), exist_ok=True)
        np.save(os.path.join(run_dir, "visits", f"visits_E{epoch:06d}.npy"), visits)
        logger.image(step, "explore/visits", visit_image(visits, exploration))
    return end_detection


def visit_image(visits: np.ndarray, exploration, scale: int = 4) -> np.ndarray:
    """A visit-count map (row = y) as an RGB image with y up, log colour scale, the env's walls
    (``exploration``: its declared ``envs_mjx.base.Exploration``) drawn in black."""
    from matplotlib import colormaps

    v = np.log1p(visits.astype(np.float64))
    v = v / max(v.max(), 1e-9)
    img = (colormaps["viridis"](v)[..., :3] * 255).astype(np.uint8)
    img[visits == 0] = 255
    img = img[::-1].repeat(scale, 0).repeat(scale, 1)  # y up
    (x0, x1), (y0, y1) = exploration.extent
    h, w = img.shape[:2]

    def px(x, y):
        return int(round((x - x0) / (x1 - x0) * (w - 1))), int(round((y1 - y) / (y1 - y0) * (h - 1)))
    for (xa, ya), (xb, yb) in exploration.walls:
        (ca, ra), (cb, rb) = px(xa, ya), px(xb, yb)
        img[min(ra, rb):max(ra, rb) + 1, min(ca, cb):max(ca, cb) + 1] = 0
    return img


def _epoch_scalars(logs: dict, xcfg: xsrl.XSRLConfig) -> dict[str, float]:
    steps, ep = logs["steps"], logs["epoch"]
    out = {"train/loss_next_obs": float(np.mean(np.asarray(steps["loss_next_obs"]))),
           "train/episodes_done": float(np.sum(np.asarray(steps["done"])))}
    if "bump/resample_rounds" in steps:
        out["bump/resample_rounds"] = float(np.mean(np.asarray(steps["bump/resample_rounds"])))
        out["bump/unresolved"] = float(np.sum(np.asarray(steps["bump/unresolved"])))
    if xcfg.uses_policy:
        mask = np.asarray(steps["pi/updated"])
        for k, v in steps.items():
            if k.startswith("pi/") and k != "pi/updated" and mask.any():
                v = np.asarray(v)[mask]
                if v.ndim == 2:
                    for p in range(v.shape[1]):
                        out[f"{k}{p + 1}"] = float(v[:, p].mean())
                else:
                    out[k] = float(v.mean())
        for p, r in enumerate(np.asarray(ep["R_pi"])):
            out[f"pi/R_pi{p + 1}"] = float(r)
        if "reset_event" in ep:
            out["pi/reset_event"] = float(ep["reset_event"])
            out["pi/keep_first"] = float(ep["keep_first"])
    return out


def _reconstruction(carry: xsrl_epoch.Carry, xcfg: xsrl.XSRLConfig, spec: xsrl.Spec) -> np.ndarray:
    """Agent 0: its current observation (top) and the prediction sigmoid(omega(s_t)) made for it (bottom)."""
    nets = xsrl.make_nets(xcfg, spec)
    pred = jax.nn.sigmoid(nets.omega.apply(carry.xsrl.omega, carry.s[:1]))[0]  # [H, W, C]
    pixels = carry.env_state if isinstance(carry.env_state, jax.Array) else carry.env_state.obs["pixels"]  # host env
    return runner.reconstruction_image(pixels[0], pred, spec.n_stack)


def _policy_video(venv, carry: xsrl_epoch.Carry, xcfg: xsrl.XSRLConfig, spec: xsrl.Spec, steps: int) -> np.ndarray:
    """Frames of agent 0 (pi1) over ``steps`` decisions from a fresh episode, uint8[T, 64, 64, 3]."""
    frames = _rollout_frames(venv.env, xcfg, spec, steps)(carry.xsrl, carry.key)
    return np.asarray(frames)


@functools.lru_cache(maxsize=PROGRAMS_KEPT)
def _rollout_frames(env, xcfg, spec, steps):
    nets = xsrl.make_nets(xcfg, spec)
    one = xsrl.XSRLConfig(**{**dataclasses.asdict(xcfg), "num_envs": xcfg.n_policies,
                             "pi_batch_size": xcfg.n_policies, "epoch_steps": xcfg.pi_update})

    @jax.jit
    def rollout(st, key):
        k0, k1, k2 = jax.random.split(key, 3)
        es = jax.vmap(env.reset)(jax.random.split(k0, one.num_envs))
        s = xsrl.reset_state(nets, one, st.phi, xsrl.pixels_to_input(es.obs["pixels"]), k1, spec.action_dim)

        def body(c, k):
            es, s = c
            a, _ = xsrl.act(nets, one, st, s, k, spec.action_dim)
            o = xsrl.pixels_to_input(es.obs["pixels"])
            es2 = jax.vmap(env.step)(es, a)
            s2 = xsrl.phi_apply(nets, st.phi, o, s, a)
            return (es2, s2), es2.obs["pixels"][0, -3:].transpose(1, 2, 0)

        return jax.lax.scan(body, (es, s), jax.random.split(k2, steps))[1]

    return rollout
