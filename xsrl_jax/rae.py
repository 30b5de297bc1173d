"""RAE baseline (spec 5): a regularised auto-encoder of the current stacked observation, trained online.

    python -m xsrl_jax.rae env=pendulum seed=0
    python -m xsrl_jax.rae env=pendulum rae.explor=true rae.explor_policy=runs/transfer/pendulum/ground_truth_s0

As the original ``ae/scriptAE.py``: 32 agents, one Adam step per env step on the current batch (no replay buffer),
input and target = the observation just received; loss per agent ``sum_pixels (x - x_hat)^2 / n_stack +
pp * lambda_z * 0.5 * |z|^2`` with ``pp = 3*64*64 / state_dim``, averaged over the agents; the decoder has Adam's
coupled L2 weight decay (1e-7), the encoder none; lr 1e-4; early stopping as XSRL (spec 3.7). The encoder is alpha's
architecture with output ``state_dim`` and the decoder omega's, ending in a sigmoid.

Data: ``RAE`` takes uniform random actions from the fixed srl start, episodes 500..531 decisions. ``RAE-explor``
(``rae.explor=true``) starts episodes from random states (task-mode initial states) with episodes of 250..281
decisions and, for pendulum and cheetah, at each step flips one coin for the whole batch: with probability 0.5 all
agents take the *stochastic* action of a ground-truth SAC policy saved by ``xsrl_jax.transfer``
(``rae.explor_policy``), otherwise uniform random actions (spec 5). In the maze, RAE-explor resets to random
positions (zone sampling) with episodes of 50..81 steps and only random actions, and every random action that would
hit a wall is drawn again (on device, ``lax.while_loop``), as the original's rejection loop.

The run directory has the layout of an XSRL run (``config.json``, ``checkpoints/``, ``metrics.jsonl``,
``summary.json`` with the test-set reconstruction error, spec 5 ``AE_nextObsEval``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import os
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

import envs_mjx
from envs_mjx.wrappers import staggered_horizons
from xsrl_jax import compile_cache
from xsrl_jax import networks as nw
from xsrl_jax import xsrl
from xsrl_jax.checkpoint import Checkpointer, template

IMAGE_PIXELS = 3 * 64 * 64  # spec 5: pp = prod([3, 64, 64]) / state_dim (not multiplied by n_stack)
EXPLOR_HORIZON = 250  # spec 5: RAE-explor torque envs, episodes of 250..281 decisions
EXPLOR_STAGGER = 31
MAZE_EXPLOR_HORIZON = 50  # spec 5: RAE-explor maze, episodes of 50..81 steps
MAX_BUMP_TRIES = 500  # spec 3.1: the original's rejection loop asserts after 500 tries


class RAEError(RuntimeError):
    """A run that cannot go on (NaN loss, incompatible checkpoint, missing exploration policy, ...)."""


@dataclasses.dataclass(frozen=True)
class RAEConfig:
    state_dim: int = 20
    num_envs: int = 32
    lr: float = 1e-4  # encoder and decoder
    latent_lambda: float = 1e-6  # decoder_latent_lambda
    weight_decay: float = 1e-7  # decoder only, Adam's coupled L2 (PyTorch Adam weight_decay)
    epoch_steps: int = 2048
    explor: bool = False
    explor_policy: str | None = None  # RAE-explor: a transfer run directory (repr=ground_truth) of this env
    explor_prob: float = 0.5
    init: str = "torch"
    impl: str = "auto"

    def __post_init__(self):
        if self.state_dim < 1 or self.num_envs < 1 or self.epoch_steps < 1:
            raise ValueError("state_dim, num_envs and epoch_steps must be >= 1")
        if not 0.0 <= self.explor_prob <= 1.0:
            raise ValueError(f"explor_prob must lie in [0, 1], got {self.explor_prob}")

    @property
    def latent_weight(self) -> float:
        return IMAGE_PIXELS / self.state_dim * self.latent_lambda


def rae_config(cfg: dict, num_envs: int) -> RAEConfig:
    cfg = dict(cfg)
    fields = {f.name for f in dataclasses.fields(RAEConfig)} - {"num_envs"}
    unknown = sorted(set(cfg) - fields)
    if unknown:
        raise ValueError(f"unknown rae option(s) {unknown}; valid options: {sorted(fields)}")
    return RAEConfig(num_envs=int(num_envs), **cfg)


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
    if name == "maze":  # spec 5: random reset position (zone sampling) and heading, episodes of 50..81 steps
        options.setdefault("start", "random")
        options.setdefault("srl_horizon", MAZE_EXPLOR_HORIZON)
        return envs_mjx.make(name, mode="srl", num_envs=cfg.num_envs, check_actions=False, **options)
    options.setdefault("task_horizon", EXPLOR_HORIZON)
    options.setdefault("terminate_on_fall", False)
    venv = envs_mjx.make(name, mode="task", num_envs=cfg.num_envs, check_actions=False, **options)
    venv.horizons = staggered_horizons(venv.config.task_horizon, EXPLOR_STAGGER, cfg.num_envs)
    return venv


def explor_policy(env_name: str, cfg: RAEConfig) -> Callable | None:
    """RAE-explor on pendulum/cheetah: the stochastic ground-truth SAC policy ``(gt[B, D], key) -> a[B, A]``."""
    if not cfg.explor or env_name == "maze":
        return None
    if not cfg.explor_policy:
        raise RAEError(f"RAE-explor on {env_name} takes half its steps from a ground-truth SAC policy: pass "
                       f"rae.explor_policy=<run dir of `python -m xsrl_jax.transfer env={env_name} "
                       f"repr=ground_truth`>")
    from xsrl_jax import transfer

    policy, _ = transfer.load_policy(cfg.explor_policy, deterministic=False, env_name=env_name,
                                     repr_name="ground_truth")
    return policy


def resample_bumps(env, env_state, a: jax.Array, key: jax.Array, max_tries: int = MAX_BUMP_TRIES):
    """spec 3.1/5 (maze): uniform actions that would hit a wall are drawn again, agent by agent, until none does
    (at most ``max_tries`` rounds). Returns (actions, number of agents still colliding)."""
    bumps = jax.vmap(env.bump)

    def cond(c):
        i, _, bad, _ = c
        return (i < max_tries) & jnp.any(bad)

    def body(c):
        i, a, bad, k = c
        k, k1 = jax.random.split(k)
        a = jnp.where(bad[:, None], jax.random.uniform(k1, a.shape, minval=-1.0, maxval=1.0), a)
        return i + 1, a, bumps(env_state, a), k

    _, a, bad, _ = jax.lax.while_loop(cond, body, (jnp.int32(0), a, bumps(env_state, a), key))
    return a, jnp.sum(bad)


def make_step(venv, cfg: RAEConfig, n_stack: int, policy: Callable | None):
    nets = make_nets(cfg, n_stack)
    A = venv.action_size
    has_bump = hasattr(venv.env, "bump")  # the maze: no random action hits a wall (spec 5)

    def step(carry: Carry) -> tuple[Carry, dict]:
        key, k_act, k_coin, k_pi, k_bump = jax.random.split(carry.key, 5)
        a = jax.random.uniform(k_act, (cfg.num_envs, A), minval=-1.0, maxval=1.0)
        unresolved = jnp.zeros((), jnp.int32)
        if has_bump:
            a, unresolved = resample_bumps(venv.env, carry.env_state, a, k_bump)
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


# -------------------------------------------------------------------------------------------- loading (RL)
def load_encoder(run_dir: str, env, state_dim: int | None = None, epoch: int | None = None) -> dict:
    """The encoder of an RAE run directory: ``{'encoder', 'params', 'state_dim', 'epoch', 'explor', 'config'}``.
    Refused (``transfer.ReprError``) if missing, trained on another env, or of another state dimension."""
    from xsrl_jax import transfer

    cfg = transfer._read_run_config(run_dir, "RAE", "python -m xsrl_jax.rae env=... seed=...")
    if "rae" not in cfg:
        raise transfer.ReprError(f"{run_dir!r} is not an RAE run directory (its config.json has no 'rae' "
                                 f"section: an XSRL run? use repr=xsrl)")
    transfer._check_env(cfg, run_dir, env, "RAE")
    rcfg = rae_config(cfg["rae"], int(cfg["num_envs"]))
    if state_dim is not None and int(state_dim) != rcfg.state_dim:
        raise transfer.ReprError(f"RAE run {run_dir!r} has state dimension {rcfg.state_dim}, not the requested "
                                 f"repr.state_dim={state_dim}")
    venv = make_env(cfg["env"], dataclasses.replace(rcfg, explor_policy=None))
    spec = xsrl.Spec(n_stack=venv.config.n_stack, action_dim=venv.action_size, image_size=venv.config.image_size)
    transfer._check_spec(spec, env, run_dir, "RAE")
    target = template(lambda k: init_carry(venv, rcfg, k), jax.random.PRNGKey(0))
    carry, meta = transfer._restore(os.path.join(run_dir, "checkpoints"), target, epoch, run_dir, "RAE")
    return {"encoder": make_nets(rcfg, spec.n_stack).encoder, "params": carry.rae.enc, "state_dim": rcfg.state_dim,
            "epoch": int(meta["epoch"]), "explor": rcfg.explor, "config": cfg}


# --------------------------------------------------------------------------------------------------------- run
def run(cfg: dict) -> dict:
    """Trains an RAE from a plain config dict (the resolved Hydra config); returns the summary."""
    from xsrl_jax import evaluate
    from xsrl_jax.logging import Progress, RunLogger
    from xsrl_jax.train import check_resumable, start_or_resume

    for noisy in ("absl", "jax._src.xla_bridge", "orbax"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    compile_cache.enable(cfg.get("compile_cache"))
    num_envs = int(cfg["num_envs"])
    rcfg = rae_config(cfg["rae"], num_envs)
    env_name = cfg["env"]["name"]
    venv = make_env(cfg["env"], rcfg)
    policy = explor_policy(env_name, rcfg)
    n_stack = venv.config.n_stack
    nets = make_nets(rcfg, n_stack)
    run_dir = cfg["run_dir"]
    ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"), max_to_keep=int(cfg.get("checkpoint_keep", 2)))
    fingerprint = {"env": cfg["env"], "rae": cfg["rae"], "num_envs": num_envs, "seed": int(cfg["seed"])}
    resume_step = check_resumable(ckpt, cfg, fingerprint, RAEError)  # a refusal leaves the run dir as it was
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump(cfg, f, indent=1, default=str)

    epoch_fn = jax.jit(make_epoch(venv, rcfg, n_stack, policy), donate_argnums=0)
    init = functools.partial(init_carry, venv, rcfg)
    key = jax.random.PRNGKey(int(cfg["seed"]))
    # a resume restores every leaf: its target is traced, not computed (no env reset to compile)
    carry = jax.jit(init)(key) if resume_step is None else template(init, key)
    es = cfg["early_stopping"]
    carry, _, epoch, stopper = start_or_resume(ckpt, carry, cfg, resume_step)

    logger = RunLogger(run_dir, tensorboard=bool(cfg.get("tensorboard", True)))
    testset = evaluate.load_or_make_testset(env_name, cfg.get("testset_dir", "runs/testsets"),
                                            dict(cfg["env"].get("options") or {}))
    eval_fn = evaluate.jit_on_testset(lambda enc, dec, ts: reconstruction_error(nets, enc, dec, ts, n_stack),
                                      testset, keys=("observations",))
    steps_per_epoch = rcfg.epoch_steps
    max_steps = int(cfg.get("max_steps", 0)) or None
    max_epochs = int(cfg["max_epochs"])
    if max_steps:
        max_epochs = min(max_epochs, math.ceil(max_steps / steps_per_epoch))
    progress = Progress(total=max_epochs * steps_per_epoch, initial=epoch * steps_per_epoch,
                        disable=not cfg.get("progress", True))
    summary: dict[str, Any] = {"run_dir": run_dir, "stopped": "max_epochs", "explor": rcfg.explor}
    try:
        while epoch < max_epochs:
            t0 = time.perf_counter()
            new_carry, logs = epoch_fn(carry)
            losses = np.asarray(logs["loss"])
            dt = time.perf_counter() - t0
            if not np.all(np.isfinite(losses)):
                raise RAEError(f"NaN/inf RAE loss in epoch {epoch + 1}; stopped, the last good checkpoint "
                               f"(epoch {epoch}) is kept in {ckpt.directory}")
            carry = new_carry
            epoch += 1
            scalars = {"train/loss": float(losses.mean()),
                       "train/reconstruction": float(np.mean(logs["reconstruction"])),
                       "train/latent": float(np.mean(logs["latent"])),
                       "train/episodes_done": float(np.sum(logs["done"])),
                       "train/policy_fraction": float(np.mean(logs["policy_step"])),
                       "train/bump_unresolved": float(np.sum(logs["bump_unresolved"])),
                       "steps_per_s": steps_per_epoch / dt}
            if cfg.get("eval_every", 1) and epoch % int(cfg["eval_every"]) == 0:
                scalars["test/reconstruction_error"] = float(eval_fn(carry.rae.enc, carry.rae.dec))
            scalars.update(evaluate.epoch_probes_encoder(cfg, epoch, nets.encoder, carry.rae.enc, env_name,
                                                            dict(cfg["env"].get("options") or {})))
            if es["enabled"]:
                stop = stopper.update(scalars["train/loss"])
            else:
                stopper.history.append(scalars["train/loss"])
                stop = False
            step = epoch * steps_per_epoch
            logger.scalars(step, scalars)
            if cfg.get("recon_every", 1) and epoch % int(cfg["recon_every"]) == 0:
                logger.image(step, "reconstruction", _reconstruction(nets, carry, n_stack))
            ckpt.save(epoch, carry, {"epoch": epoch, "fingerprint": fingerprint, "early_stopping": stopper.to_json()})
            progress.update(steps_per_epoch, loss=f"{scalars['train/loss']:.2f}")
            if stop:
                summary["stopped"] = "early_stopping"
                break
            if max_steps and step >= max_steps:
                summary["stopped"] = "max_steps"
                break
    finally:
        progress.close()
        logger.close()
        ckpt.close()
    summary.update(epochs=epoch, steps=epoch * steps_per_epoch,
                   final_loss=stopper.history[-1] if stopper.history else None, loss_history=stopper.history)
    if epoch:
        summary["test_reconstruction_error"] = float(eval_fn(carry.rae.enc, carry.rae.dec))
    with open(os.path.join(run_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    return summary


def _reconstruction(nets: Nets, carry: Carry, n_stack: int) -> np.ndarray:
    """Agent 0's current observation (top) and its reconstruction (bottom), stacked frames side by side."""
    o = xsrl.pixels_to_input(carry.env_state.obs["pixels"][:1])
    x_hat = jax.nn.sigmoid(nets.decoder.apply(carry.rae.dec, nets.encoder.apply(carry.rae.enc, o)))[0]
    obs = np.asarray(carry.env_state.obs["pixels"][0]).transpose(1, 2, 0)
    pred = np.asarray(jnp.clip(x_hat * 255 + 0.5, 0, 255)).astype(np.uint8)
    row = lambda x: np.concatenate([x[..., 3 * i:3 * i + 3] for i in range(n_stack)], 1)  # noqa: E731
    return np.concatenate([row(obs), row(pred)], 0)


def register_resolvers() -> None:
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("rae_name"):
        OmegaConf.register_new_resolver("rae_name", lambda explor: "rae_explor" if explor else "rae")


def main() -> None:
    import hydra
    from omegaconf import OmegaConf

    register_resolvers()

    @hydra.main(config_path="conf_transfer", config_name="rae", version_base="1.3")
    def _main(cfg) -> None:
        summary = run(OmegaConf.to_container(cfg, resolve=True))
        print(json.dumps({k: v for k, v in summary.items() if k != "loss_history"}, indent=1))

    _main()


if __name__ == "__main__":
    main()
