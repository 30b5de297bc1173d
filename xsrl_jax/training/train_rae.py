"""The RAE trainer (spec 5): the runner's algorithm for an RAE, its programs, and the encoder of a finished run.

The run directory has the layout of an XSRL run (``config.json``, ``checkpoints/``, ``metrics.jsonl``,
``summary.json`` with the test-set reconstruction error, spec 5 ``AE_nextObsEval``). The model and its epoch are
:mod:`xsrl_jax.algos.rae`'s.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from typing import Any, Callable

import jax
import numpy as np

import envs_mjx
from xsrl_jax import rules
from xsrl_jax.algos import xsrl
from xsrl_jax.algos.rae import init_carry, make_env, make_epoch, make_nets, rae_config, reconstruction_error
from xsrl_jax.config import PROGRAMS_KEPT, RAEConfig
from xsrl_jax.errors import RAEError, ReprError
from xsrl_jax.eval import testsets
from xsrl_jax.training import policies, runner, runs
from xsrl_jax.training.checkpoint import template


def explor_policy(env_name: str, cfg: RAEConfig) -> Callable | None:
    """RAE-explor on envs whose random starts take a policy: the stochastic ground-truth SAC policy
    ``(gt[B, D], key) -> a[B, A]``."""
    if not cfg.explor or not envs_mjx.offers(env_name).random_starts.policy:
        return None
    if not cfg.explor_policy:
        raise RAEError(f"RAE-explor on {env_name} takes half its steps from a ground-truth SAC policy: pass "
                       f"rae.explor_policy=<run dir of `python -m xsrl_jax.transfer env={env_name} "
                       f"repr=ground_truth`>")
    policy, _ = policies.load_policy(cfg.explor_policy, deterministic=False, env_name=env_name, repr_name="ground_truth")
    return policy


# -------------------------------------------------------------------------------------------- loading (RL)
def load_encoder(run_dir: str, env, state_dim: int | None = None, epoch: int | None = None,
                 impl: str | None = None) -> dict:
    """The encoder of an RAE run directory: ``{'encoder', 'params', 'state_dim', 'epoch', 'explor', 'config'}``, its
    convolutions in formulation ``impl`` (None: the run's; the parameters are the same for every impl). Refused
    (:class:`xsrl_jax.ReprError`) if missing, trained on another env, or of another state dimension."""
    cfg = runs.read_config(run_dir, "RAE", "python -m xsrl_jax.rae env=... seed=...")
    if "rae" not in cfg:
        raise ReprError(f"{run_dir!r} is not an RAE run directory (its config.json has no 'rae' "
                             f"section: an XSRL run? use repr=xsrl)")
    runs.check_env(cfg, run_dir, env, "RAE")
    rcfg = rae_config(cfg["rae"], int(cfg["num_envs"]))
    if state_dim is not None and int(state_dim) != rcfg.state_dim:
        raise ReprError(f"RAE run {run_dir!r} has state dimension {rcfg.state_dim}, not the requested "
                             f"repr.state_dim={state_dim}")
    venv = make_env(cfg["env"], dataclasses.replace(rcfg, explor_policy=None))
    spec = runs.spec_of(venv)
    runs.check_spec(spec, env, run_dir, "RAE")
    target = template(lambda k: init_carry(venv, rcfg, k), jax.random.PRNGKey(0))
    carry, meta = runs.restore(run_dir, target, epoch, "RAE")
    nets = make_nets(rcfg if impl is None else dataclasses.replace(rcfg, impl=impl), spec.n_stack)
    return {"encoder": nets.encoder, "params": carry.rae.enc, "state_dim": rcfg.state_dim,
            "epoch": int(meta["epoch"]), "explor": rcfg.explor, "config": cfg}


# --------------------------------------------------------------------------------------------------------- run
@dataclasses.dataclass(frozen=True)
class Programs:
    """The env, the exploration policy (RAE-explor) and the jitted programs of an RAE config: ``init(key) ->
    carry`` (``raw_init``: the same, not jitted, for a restore template), ``epoch(carry) -> (carry, logs)`` (the carry
    donated) and ``error(enc, dec, testset arrays)`` (spec 5)."""

    venv: Any
    policy: Callable | None
    raw_init: Callable
    init: Callable
    epoch: Callable
    error: Callable




def programs(env_cfg: dict, rcfg: RAEConfig) -> Programs:
    """The :class:`Programs` of an env config and an RAE config, built once per process (another seed, a resume, a
    population member reuses them; the seed is an argument of ``init``)."""
    return _programs(json.dumps(env_cfg, sort_keys=True, default=str), rcfg)


@functools.lru_cache(maxsize=PROGRAMS_KEPT)
def _programs(env_json: str, rcfg: RAEConfig) -> Programs:
    env_cfg = json.loads(env_json)
    venv = make_env(env_cfg, rcfg)
    policy = explor_policy(env_cfg["name"], rcfg)
    n_stack = venv.config.n_stack
    nets = make_nets(rcfg, n_stack)
    init = functools.partial(init_carry, venv, rcfg)
    return Programs(venv=venv, policy=policy, raw_init=init, init=jax.jit(init),
                    epoch=jax.jit(make_epoch(venv, rcfg, n_stack, policy), donate_argnums=0),
                    error=jax.jit(lambda enc, dec, ts: reconstruction_error(nets, enc, dec, ts, n_stack)))


def fingerprint(cfg: dict, rcfg: RAEConfig) -> dict:
    """What a checkpoint of this run must have been made with to be resumed."""
    return {"env": cfg["env"], "rae": cfg["rae"], "num_envs": rcfg.num_envs, "seed": int(cfg["seed"])}


def run(cfg: dict) -> dict:
    """Trains an RAE from a plain config dict (the resolved Hydra config); returns the summary."""
    runner.setup(cfg)
    rules.validate(cfg, None, rules.RULES["rae"])  # types and ranges (ConfigError)
    rcfg = rae_config(cfg["rae"], int(cfg["num_envs"]))
    progs = programs(cfg["env"], rcfg)
    run_dir = runner.RunDir(cfg, fingerprint(cfg, rcfg), RAEError)  # a refusal leaves the run dir as it was
    try:
        algo = RAEAlgorithm(cfg, rcfg, progs)
    except BaseException:
        run_dir.close()
        raise
    return runner.run(cfg, algo, run_dir, {"explor": rcfg.explor})


class RAEAlgorithm(runner.Algorithm):
    """The RAE for the runner: its jitted epoch, scalars and test-set reconstruction error."""

    error = RAEError
    loss_name = "RAE loss"
    loss_key = "train/loss"
    eval_name = "reconstruction_error"
    progress_desc = "rae"

    def __init__(self, cfg: dict, rcfg: RAEConfig, progs: Programs):
        self.cfg, self.rcfg, self.n_stack = cfg, rcfg, progs.venv.config.n_stack
        self.num_envs, self.steps_per_epoch = rcfg.num_envs, rcfg.epoch_steps
        self.nets = make_nets(rcfg, self.n_stack)
        self.epoch, self.init = progs.epoch, progs.init
        self.template = lambda key: template(progs.raw_init, key)
        testset = testsets.load_or_make_testset(cfg["env"]["name"], cfg.get("testset_dir", "runs/testsets"),
                                                dict(cfg["env"].get("options") or {}))
        self._error = testsets.bind_testset(progs.error, testset, keys=("observations",))

    def evaluate(self, carry) -> float:
        return self._error(carry.rae.enc, carry.rae.dec)

    def losses(self, logs: dict) -> np.ndarray:
        return logs["loss"]

    def probes(self, carry, epoch: int) -> dict[str, float]:
        return testsets.epoch_probes_encoder(self.cfg, epoch, self.nets.encoder, carry.rae.enc, self.cfg["env"]["name"],
                                             dict(self.cfg["env"].get("options") or {}))

    def metrics(self, carry, logs: dict) -> dict[str, float]:
        return {"train/loss": float(np.asarray(logs["loss"]).mean()),
                "train/reconstruction": float(np.mean(logs["reconstruction"])),
                "train/latent": float(np.mean(logs["latent"])),
                "train/episodes_done": float(np.sum(logs["done"])),
                "train/policy_fraction": float(np.mean(logs["policy_step"])),
                "train/bump_unresolved": float(np.sum(logs["bump_unresolved"]))}

    def reconstruction(self, carry) -> np.ndarray:
        """Agent 0's current observation (top) and its reconstruction (bottom)."""
        nets = self.nets
        o = xsrl.pixels_to_input(carry.env_state.obs["pixels"][:1])
        x_hat = jax.nn.sigmoid(nets.decoder.apply(carry.rae.dec, nets.encoder.apply(carry.rae.enc, o)))[0]
        return runner.reconstruction_image(carry.env_state.obs["pixels"][0], x_hat, self.n_stack)
