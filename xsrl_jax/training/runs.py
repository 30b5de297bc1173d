"""Run directories: what a run writes (``config.json``, ``summary.json``), and what reads them back (the config, a
checkpoint restored over a template, the XSRL run's learner). ``rae``, ``representations``, ``sac`` and
``evaluate`` read runs through this module; the trainers write through it.

Layout of an XSRL or RAE run directory: ``config.json`` (the resolved config), ``checkpoints/`` (Orbax, one per
epoch, the last few kept), ``metrics.jsonl`` and TensorBoard events, ``images/``, ``videos/``, ``summary.json``.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, Callable

import jax

import envs_mjx
from xsrl_jax import config
from xsrl_jax.training import host
from xsrl_jax.algos import xsrl
from xsrl_jax.algos import xsrl_epoch
from xsrl_jax.errors import CheckpointError, NotARunDir, ReprError  # noqa: F401 (runs.ReprError)
from xsrl_jax.training.checkpoint import Checkpointer, template

CONFIG = "config.json"
SUMMARY = "summary.json"


# ------------------------------------------------------------------------------------------------------- writing
def write_config(run_dir: str, cfg: dict) -> None:
    os.makedirs(run_dir, exist_ok=True)
    write_json(os.path.join(run_dir, CONFIG), cfg)


def write_summary(run_dir: str, summary: dict) -> None:
    write_json(os.path.join(run_dir, SUMMARY), summary)


def write_json(path: str, obj) -> None:
    with open(path, "w") as f:
        json.dump(obj, f, indent=1, default=str)


# ------------------------------------------------------------------------------------------------------- reading
def read_config(run_dir: str, what: str = "XSRL", train_cmd: str = "python -m xsrl_jax.train env=... seed=...") -> dict:
    """``config.json`` of a run directory; :class:`NotARunDir` (naming ``train_cmd``) if there is none."""
    if not os.path.isdir(run_dir):
        article = "an" if what[0] in "AEIORUX" else "a"  # an XSRL, an RAE, a transfer
        raise NotARunDir(f"{run_dir!r} does not exist: not {article} {what} run directory; train one with "
                         f"`{train_cmd}`")
    path = os.path.join(run_dir, CONFIG)
    if not os.path.exists(path):
        raise NotARunDir(f"{run_dir!r} is not a {what} run directory (no config.json); train one with `{train_cmd}`")
    with open(path) as f:
        return json.load(f)


def restore(run_dir: str, target, epoch: int | None = None, what: str = "XSRL", sub: str = "checkpoints"):
    """Checkpoint ``epoch`` (None: the latest) of ``run_dir/sub`` restored over ``target``: (tree, meta)."""
    ckpt_dir = os.path.join(run_dir, sub)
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


def env_name_of(env) -> str:
    """The registry name of a JAX env instance."""
    return envs_mjx.name_of(env)


def check_env(run_cfg: dict, run_dir: str, env, what: str) -> None:
    """A representation transfers only to the env it was learned on."""
    run_env = run_cfg.get("env", {}).get("name")
    want = env_name_of(env)
    if run_env != want:
        raise ReprError(f"{what} run {run_dir!r} was trained on env {run_env!r}, not on {want!r}: "
                        f"a representation only transfers to the env it was learned on")


def check_spec(spec: xsrl.Spec, env, run_dir: str, what: str) -> None:
    got = (spec.n_stack, spec.action_dim, spec.image_size)
    want = (env.config.n_stack, env.action_size, env.config.image_size)
    if got != want:
        raise ReprError(f"{what} run {run_dir!r} was trained with (n_stack, action_dim, image_size) = {got}, "
                        f"the env here has {want}")


# ------------------------------------------------------------------------------------------------ configs, envs
def algo_config(algo: dict, num_envs: int) -> xsrl.XSRLConfig:
    """XSRLConfig from the ``algo`` group (its ``name`` is the ablation)."""
    algo = dict(algo)
    name = algo.pop("name")
    return config.from_dict(xsrl.XSRLConfig, algo, "algo", {"algo": name, "num_envs": num_envs},
                            tuples=("beta_hidden",))


def env_names() -> list[str]:
    """The envs ``env=...`` of the XSRL trainer accepts: the JAX envs and the host (PyBullet) ones."""
    return envs_mjx.names() + list(host.HOST_ENVS)


def on_host(name: str) -> bool:
    """Whether env ``name`` steps on the host (PyBullet, ``envs_bullet.adapter``) rather than inside jit."""
    return name in host.HOST_ENVS


def make_env(env_cfg: dict, num_envs: int, seed: int = 0):
    """A ``VecEnv`` of a JAX env, or a :class:`xsrl_jax.training.host.HostEnv` (PyBullet; agent i seeded
    ``seed + i + 1`` as the original)."""
    name = env_cfg["name"]
    if name not in env_names():
        raise ValueError(f"unknown env {name!r}; valid names: {env_names()}")
    options = dict(env_cfg.get("options") or {})
    if on_host(name):
        return host.make(name, num_envs, seed, options)
    return envs_mjx.make(name, mode="srl", num_envs=num_envs, check_actions=False, **options)


def spec_of(venv) -> xsrl.Spec:
    return xsrl.Spec(n_stack=venv.config.n_stack, action_dim=venv.action_size, image_size=venv.config.image_size)


@dataclasses.dataclass(frozen=True)
class XSRLRun:
    """A restored XSRL run: its config, learner, networks and the test set it is scored on."""

    config: dict
    xcfg: xsrl.XSRLConfig
    spec: xsrl.Spec
    carry: Any
    meta: dict
    testset: tuple[str, dict]  # (env name, options) of its test set

    @property
    def nets(self) -> xsrl.Nets:
        return xsrl.make_nets(self.xcfg, self.spec)

    @property
    def epoch(self) -> int:
        return int(self.meta["epoch"])


def load_xsrl(run_dir: str, epoch: int | None = None,
              check: Callable[[dict, xsrl.XSRLConfig, xsrl.Spec], None] | None = None) -> XSRLRun:
    """Checkpoint ``epoch`` (None: the latest) of an XSRL run directory (``python -m xsrl_jax.train``); refused
    (:class:`ReprError`) if it is not one or has no checkpoint. ``check(config, xcfg, spec)`` may refuse it before
    anything is restored. A host env's run starts no host env."""
    cfg = read_config(run_dir)
    if "algo" not in cfg:
        other = " (an RAE run? use repr=rae)" if "rae" in cfg else ""
        raise ReprError(f"{run_dir!r} is not an XSRL run directory: its config.json has no 'algo' section{other}")
    num_envs = int(cfg["num_envs"])
    xcfg = algo_config(cfg["algo"], num_envs)
    options = dict(cfg["env"].get("options") or {})
    if on_host(cfg["env"]["name"]):  # maze_bullet: no PyBullet env is started to read its run
        hc = host.HostConfig()
        spec = xsrl.Spec(n_stack=hc.n_stack, action_dim=host.ACTION_SIZE, image_size=hc.image_size)
        target = host.carry_template(num_envs, xcfg, spec)
        testset = host.testset_of(options)
    else:
        venv = make_env(cfg["env"], num_envs)
        spec = spec_of(venv)
        target = template(lambda k: xsrl_epoch.init_carry(venv, xcfg, spec, k), jax.random.PRNGKey(0))
        testset = (cfg["env"]["name"], options)
    if check is not None:
        check(cfg, xcfg, spec)
    carry, meta = restore(run_dir, target, epoch, "XSRL")
    return XSRLRun(cfg, xcfg, spec, carry, meta, testset)
