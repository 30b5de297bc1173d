"""Training CLI: ``python -m xsrl_jax.train env=cheetah algo=xsrl seed=0 [key=value ...]`` (Hydra).

Config groups: ``env/`` (pendulum, cheetah), ``algo/`` (xsrl, xsrl_maxent, xsrl_random), ``preset/`` (quick).
Multirun over seeds: ``python -m xsrl_jax.train -m seed=0,1,2``. A run directory holds the resolved config, the
TensorBoard events and ``metrics.jsonl``, reconstructions and policy videos, Orbax checkpoints (one per epoch) and
``summary.json``. ``resume=true`` continues a killed run bit-for-bit from its last checkpoint.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import os
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from xsrl_jax import compile_cache, evaluate, host, parallel, xsrl
from xsrl_jax.checkpoint import Checkpointer, CheckpointError, template
from xsrl_jax.logging import Progress, RunLogger


class TrainingError(RuntimeError):
    """A run that cannot go on (NaN loss, incompatible checkpoint, ...)."""


# ------------------------------------------------------------------------------------------------- config checks
def algo_config(algo: dict, num_envs: int) -> xsrl.XSRLConfig:
    """XSRLConfig from the ``algo`` group; unknown keys are refused with the valid ones."""
    algo = dict(algo)
    name = algo.pop("name")
    fields = {f.name for f in dataclasses.fields(xsrl.XSRLConfig)} - {"algo", "num_envs"}
    unknown = sorted(set(algo) - fields)
    if unknown:
        raise ValueError(f"unknown algo option(s) {unknown}; valid options: {sorted(fields)}")
    if "beta_hidden" in algo:
        algo["beta_hidden"] = tuple(algo["beta_hidden"])
    return xsrl.XSRLConfig(algo=name, num_envs=num_envs, **algo)


def env_names() -> list[str]:
    """The envs ``env=...`` accepts: the JAX envs and the host (PyBullet) ones."""
    return envs_mjx.names() + list(host.HOST_ENVS)


def make_env(env_cfg: dict, num_envs: int, seed: int = 0):
    """A ``VecEnv`` of a JAX env, or a :class:`xsrl_jax.host.HostEnv` (``maze_bullet``; agent i seeded
    ``seed + i + 1`` as the original)."""
    name = env_cfg["name"]
    if name not in env_names():
        raise ValueError(f"unknown env {name!r}; valid names: {env_names()}")
    options = dict(env_cfg.get("options") or {})
    if name in host.HOST_ENVS:
        return host.HostEnv(num_envs, seed, options)
    return envs_mjx.make(name, mode="srl", num_envs=num_envs, check_actions=False, **options)


@dataclasses.dataclass
class EarlyStopping:
    """spec 3.7: the mean of the last ``window`` epoch losses must improve by ``rel_tol`` within ``patience``
    epochs, counted only after ``min_epochs``."""

    window: int = 40
    patience: int = 40
    min_epochs: int = 80
    rel_tol: float = 1e-4
    history: list = dataclasses.field(default_factory=list)
    best: float = math.inf
    counter: int = 0

    def update(self, epoch_loss: float) -> bool:
        """Adds an epoch's mean loss; True when training should stop."""
        self.history.append(float(epoch_loss))
        avg = float(np.mean(self.history[-self.window:]))
        if avg < self.best * (1 - self.rel_tol):
            self.best, self.counter = avg, 0
        elif len(self.history) > self.min_epochs:
            self.counter += 1
        return self.counter >= self.patience

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def check_resumable(ckpt: Checkpointer, cfg: dict, fingerprint: dict, error_cls=RuntimeError) -> int | None:
    """The checkpoint step a run would resume from (None: a fresh start), decided from the checkpoint's meta alone, so
    that a refusal comes before anything is compiled or written into the run directory.

    Checkpoints without ``resume=true`` raise ``error_cls``; a checkpoint of another config raises CheckpointError
    (never a silent restart); a corrupt latest checkpoint raises CheckpointError."""
    step = ckpt.latest_step()
    if step is None:
        return None
    if not cfg.get("resume", False):
        raise error_cls(f"{cfg['run_dir']} already holds checkpoints (last epoch {step}); pass "
                        f"resume=true to continue it, or choose another run_dir")
    meta = ckpt.read_meta(step)
    if meta.get("fingerprint") != json.loads(json.dumps(fingerprint)):
        raise CheckpointError(f"checkpoint in {cfg['run_dir']} was made with {meta.get('fingerprint')}, "
                              f"not with this config {fingerprint}: refusing to resume it")
    return step


def start_or_resume(ckpt: Checkpointer, carry, cfg: dict, step: int | None):
    """A fresh start (``step`` None), or checkpoint ``step`` of ``ckpt``: ``step`` is what ``check_resumable``
    returned, before ``carry`` (the template) was built.

    Returns (carry, meta or None, epoch, early stopper)."""
    es = cfg["early_stopping"]
    stopper = EarlyStopping(window=es["window"], patience=es["patience"], min_epochs=es["min_epochs"],
                            rel_tol=es["rel_tol"])
    if step is None:
        if cfg.get("resume", False):
            print(f"resume=true but {ckpt.directory} has no checkpoint yet: starting from scratch")
        return carry, None, 0, stopper
    carry, meta = ckpt.restore(carry, step=step)
    return carry, meta, int(meta["epoch"]), EarlyStopping(**meta["early_stopping"])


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

    def init(self, key: jax.Array) -> xsrl.Carry:
        return self.start(*self.learner(key))


PROGRAMS_KEPT = 4  # configs whose programs a process keeps (compiled code of a few MB each on the CPU)


def programs(env_cfg: dict, xcfg: xsrl.XSRLConfig) -> Programs:
    """The env and jitted programs of a JAX-env config, built once per process: another run of the same env and algo
    config (another seed, a resume, the next job of a Hydra multirun or of ``scripts/figure6.py``, the next test)
    reuses their traces and compiled code; tracing them again costs tens of seconds on a CPU (MJX's physics alone
    several). The seed is an argument of ``init``, not part of the key. The last ``PROGRAMS_KEPT`` configs are kept."""
    return _programs(json.dumps(env_cfg, sort_keys=True, default=str), xcfg)


@functools.lru_cache(maxsize=PROGRAMS_KEPT)
def _programs(env_json: str, xcfg: xsrl.XSRLConfig) -> Programs:
    env_cfg = json.loads(env_json)
    venv = make_env(env_cfg, xcfg.num_envs)
    if isinstance(venv, host.HostEnv):
        venv.close()
        raise ValueError(f"env {env_cfg['name']!r} steps on the host: it has no jitted programs")
    spec = xsrl.Spec(n_stack=venv.config.n_stack, action_dim=venv.action_size, image_size=venv.config.image_size)
    nets = xsrl.make_nets(xcfg, spec)
    return Programs(
        venv=venv,
        learner=jax.jit(lambda k: xsrl.init_learner(xcfg, spec, k)),
        start=jax.jit(lambda st, keys: xsrl.start_carry(venv, xcfg, spec, st, keys)),
        epoch=jax.jit(xsrl.make_epoch(venv, xcfg, spec), donate_argnums=0),
        error=jax.jit(lambda phi, omega, ts: evaluate.next_frame_error(nets, phi, omega, ts, spec.n_stack)))


def run(cfg: dict) -> dict:
    """Trains from a plain config dict (the resolved Hydra config); returns the summary."""
    for noisy in ("absl", "jax._src.xla_bridge", "orbax"):  # Orbax logs every save at INFO
        logging.getLogger(noisy).setLevel(logging.WARNING)
    compile_cache.enable(cfg.get("compile_cache"))
    num_envs = int(cfg["num_envs"])
    xcfg = algo_config(cfg["algo"], num_envs)  # before any compile: bad keys fail here
    if cfg["env"]["name"] in host.HOST_ENVS:
        venv = make_env(cfg["env"], num_envs, int(cfg["seed"]))
        try:
            return _run(cfg, xcfg, venv, None)
        finally:
            venv.close()
    progs = programs(cfg["env"], xcfg)
    return _run(cfg, xcfg, progs.venv, progs)


def _run(cfg: dict, xcfg: xsrl.XSRLConfig, venv, progs: Programs | None) -> dict:
    num_envs = int(cfg["num_envs"])
    on_host = isinstance(venv, host.HostEnv)
    spec = xsrl.Spec(n_stack=venv.config.n_stack, action_dim=venv.action_size, image_size=venv.config.image_size)
    run_dir = cfg["run_dir"]
    ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"), max_to_keep=int(cfg.get("checkpoint_keep", 2)))
    fingerprint = {"env": cfg["env"], "algo": cfg["algo"], "num_envs": num_envs, "seed": int(cfg["seed"])}
    resume_step = check_resumable(ckpt, cfg, fingerprint, TrainingError)  # a refusal leaves the run dir as it was
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump(cfg, f, indent=1, default=str)

    if on_host and str(cfg.get("devices", 1)) != "1":
        raise ValueError(f"devices={cfg.get('devices')}: the host env {cfg['env']['name']!r} runs on one device")
    if on_host:  # PyBullet steps on the host; the same jitted updates around it
        epoch_fn = host.make_epoch(venv, xcfg, spec)
        # a resume restores the carry over a traced template and the PyBullet envs from the saved state: no reset
        carry = (host.init_carry(venv, xcfg, spec, jax.random.PRNGKey(int(cfg["seed"]))) if resume_step is None
                 else host.carry_template(num_envs, xcfg, spec))
    else:
        key = jax.random.PRNGKey(int(cfg["seed"]))
        # a resume restores every leaf of the carry: its target is traced, not computed (no env reset to compile)
        carry = progs.init(key) if resume_step is None else template(progs.init, key)
        devices = parallel.resolve_devices(cfg.get("devices", 1), num_envs)
        if len(devices) > 1:  # agents split over the devices, gradients all-reduced inside the jitted epoch
            mesh = parallel.make_mesh(devices)
            carry = parallel.shard(carry, mesh, num_envs)
            epoch_fn = parallel.jit_epoch(xsrl.make_epoch(venv, xcfg, spec), carry, mesh, num_envs)
        else:
            epoch_fn = progs.epoch
    carry, meta, epoch, stopper = start_or_resume(ckpt, carry, cfg, resume_step)
    end_detection = None  # maze: when an agent first crossed the end-of-maze line (Figure 6)
    if meta is not None:
        end_detection = meta.get("end_detection")
        if on_host:
            if "env_state" not in meta:
                raise CheckpointError(f"checkpoint in {run_dir} has no PyBullet env state: cannot resume maze_bullet")
            obs = venv.vec.set_state(meta["env_state"])
            if not np.array_equal(obs["pixels"], np.asarray(carry.env_state)):
                raise CheckpointError(f"the PyBullet env state saved in {run_dir} does not reproduce the saved "
                                      f"observations: refusing to resume")

    logger = RunLogger(run_dir, tensorboard=bool(cfg.get("tensorboard", True)))
    ts_name, ts_options = venv.testset if on_host else (cfg["env"]["name"], dict(cfg["env"].get("options") or {}))
    testset = evaluate.load_or_make_testset(ts_name, cfg.get("testset_dir", "runs/testsets"), ts_options)
    error = progs.error if progs is not None else jax.jit(
        lambda phi, omega, ts: evaluate.next_frame_error(xsrl.make_nets(xcfg, spec), phi, omega, ts, spec.n_stack))
    eval_fn = evaluate.bind_testset(error, testset)
    steps_per_epoch = xcfg.epoch_steps
    max_steps = int(cfg.get("max_steps", 0)) or None
    max_epochs = int(cfg["max_epochs"])
    if max_steps:
        max_epochs = min(max_epochs, math.ceil(max_steps / steps_per_epoch))
    progress = Progress(total=max_epochs * steps_per_epoch, initial=epoch * steps_per_epoch,
                        disable=not cfg.get("progress", True))
    summary: dict[str, Any] = {"run_dir": run_dir, "stopped": "max_epochs"}
    try:
        while epoch < max_epochs:
            t0 = time.perf_counter()
            new_carry, logs = epoch_fn(carry)
            losses = np.asarray(logs["steps"]["loss_next_obs"])
            dt = time.perf_counter() - t0
            if not np.all(np.isfinite(losses)):
                bad = int(np.argmax(~np.isfinite(losses)))
                kept = f"the last good checkpoint (epoch {epoch}) is kept in {ckpt.directory}" if epoch else \
                    "no checkpoint was written"
                raise TrainingError(f"NaN/inf next-frame loss at step {epoch * steps_per_epoch + bad} (epoch "
                                    f"{epoch + 1}); stopped, {kept}")
            carry = new_carry
            epoch += 1
            scalars = _epoch_scalars(logs, xcfg)
            scalars["steps_per_s"] = steps_per_epoch / dt
            scalars["agent_steps_per_s"] = steps_per_epoch * num_envs / dt
            if cfg.get("eval_every", 1) and epoch % int(cfg["eval_every"]) == 0:
                scalars["test/next_frame_error"] = float(eval_fn(carry.xsrl.phi, carry.xsrl.omega))
            scalars.update(evaluate.epoch_probes(cfg, epoch, xcfg, spec, carry.xsrl.phi, ts_name, ts_options))
            stop = cfg["early_stopping"]["enabled"] and stopper.update(scalars["train/loss_next_obs"])
            if not cfg["early_stopping"]["enabled"]:
                stopper.history.append(scalars["train/loss_next_obs"])
            step = epoch * steps_per_epoch
            logger.scalars(step, scalars)
            if "explore/end_reached" in logs["steps"]:
                end_detection = _explore(logger, run_dir, logs, epoch, step, steps_per_epoch, xcfg, end_detection,
                                         int(cfg.get("visit_every", 1)), venv.env.visit_extent)
                scalars_end = {"explore/end_reached": float(end_detection is not None)}
                if end_detection is not None:
                    scalars_end["explore/end_steps"] = float(end_detection["gradients"])
                logger.scalars(step, scalars_end)
            if cfg.get("recon_every", 1) and epoch % int(cfg["recon_every"]) == 0:
                logger.image(step, "reconstruction", _reconstruction(carry, xcfg, spec))
            if cfg.get("video_every", 0) and epoch % int(cfg["video_every"]) == 0 and xcfg.uses_policy:
                logger.video(step, "discovery_policy", _policy_video(venv, carry, xcfg, spec,
                                                                     int(cfg.get("video_steps", 100))))
            meta = {"epoch": epoch, "fingerprint": fingerprint, "early_stopping": stopper.to_json(),
                    "end_detection": end_detection}
            if on_host:
                meta["env_state"] = venv.vec.get_state()
            ckpt.save(epoch, carry, meta)
            progress.update(steps_per_epoch, loss=f"{scalars['train/loss_next_obs']:.2f}")
            if stop:
                summary["stopped"] = "early_stopping"
                break
            if max_steps and step >= max_steps:
                summary["stopped"] = "max_steps"
                break
            if end_detection is not None and cfg.get("stop_at_end", False):
                summary["stopped"] = "end_reached"  # the original's --evalExplor: stop once an agent got there
                break
    finally:
        progress.close()
        logger.close()
        ckpt.close()
    summary.update(epochs=epoch, steps=epoch * steps_per_epoch, final_loss=stopper.history[-1] if stopper.history
                   else None, loss_history=stopper.history)
    if hasattr(venv.env, "explore_stats"):
        summary["end_detection"] = end_detection
    if epoch:
        summary["test_next_frame_error"] = float(eval_fn(carry.xsrl.phi, carry.xsrl.omega))
    with open(os.path.join(run_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    return summary


def _explore(logger: RunLogger, run_dir: str, logs: dict, epoch: int, step: int, steps_per_epoch: int,
             xcfg: xsrl.XSRLConfig, end_detection: dict | None, visit_every: int, extent) -> dict | None:
    """The maze's exploration record: the first training step at which any agent crossed the end-of-maze line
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
        logger.image(step, "explore/visits", visit_image(visits, extent))
    return end_detection


def visit_image(visits: np.ndarray, extent, scale: int = 4) -> np.ndarray:
    """A visit-count map (row = y) as an RGB image with y up, log colour scale, maze walls drawn in black."""
    from matplotlib import colormaps

    v = np.log1p(visits.astype(np.float64))
    v = v / max(v.max(), 1e-9)
    img = (colormaps["viridis"](v)[..., :3] * 255).astype(np.uint8)
    img[visits == 0] = 255
    img = img[::-1].repeat(scale, 0).repeat(scale, 1)  # y up
    (x0, x1), (y0, y1) = extent
    h, w = img.shape[:2]
    from envs_mjx.maze import UNIT

    def px(x, y):
        return int(round((x - x0) / (x1 - x0) * (w - 1))), int(round((y1 - y) / (y1 - y0) * (h - 1)))
    for (xa, ya), (xb, yb) in [((0, 0), (6, 0)), ((0, 4.5), (6, 4.5)), ((0, 0), (0, 4.5)), ((UNIT, UNIT), (6, UNIT)),
                               ((UNIT, 2 * UNIT), (6, 2 * UNIT)), ((UNIT, UNIT), (UNIT, 2 * UNIT)), ((6, 0), (6, UNIT)),
                               ((6, 2 * UNIT), (6, 4.5))]:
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


def _reconstruction(carry: xsrl.Carry, xcfg: xsrl.XSRLConfig, spec: xsrl.Spec) -> np.ndarray:
    """Agent 0: its current observation (top) and the prediction sigmoid(omega(s_t)) made for it (bottom),
    the stacked frames side by side, uint8[2*64, n_stack*64, 3]."""
    nets = xsrl.make_nets(xcfg, spec)
    pred = jax.nn.sigmoid(nets.omega.apply(carry.xsrl.omega, carry.s[:1]))[0]  # [H, W, C]
    pixels = carry.env_state if isinstance(carry.env_state, jax.Array) else carry.env_state.obs["pixels"]  # host env
    obs = np.asarray(pixels[0]).transpose(1, 2, 0)
    pred = np.asarray(jnp.clip(pred * 255 + 0.5, 0, 255)).astype(np.uint8)
    n = spec.n_stack
    row = lambda x: np.concatenate([x[..., 3 * i:3 * i + 3] for i in range(n)], 1)  # noqa: E731
    return np.concatenate([row(obs), row(pred)], 0)


def _policy_video(venv, carry: xsrl.Carry, xcfg: xsrl.XSRLConfig, spec: xsrl.Spec, steps: int) -> np.ndarray:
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


def main() -> None:
    import hydra
    from omegaconf import OmegaConf

    @hydra.main(config_path="conf", config_name="config", version_base="1.3")
    def _main(cfg) -> None:
        summary = run(OmegaConf.to_container(cfg, resolve=True))
        print(json.dumps({k: v for k, v in summary.items() if k != "loss_history"}, indent=1))

    _main()


if __name__ == "__main__":
    main()
