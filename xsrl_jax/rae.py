"""RAE baseline (spec 5): a regularised auto-encoder of the current stacked observation, trained online.

    python -m xsrl_jax.rae env=pendulum seed=0
    python -m xsrl_jax.rae env=pendulum rae.explor=true rae.explor_policy=runs/transfer/pendulum/ground_truth_s0
    python -m xsrl_jax.rae env=pendulum seeds=[0,1,2]      # a population: one vmapped program (xsrl_jax.population_rae)

As the original ``ae/scriptAE.py``: 32 agents, one Adam step per env step on the current batch (no replay buffer),
input and target = the observation just received; loss per agent ``sum_pixels (x - x_hat)^2 / n_stack +
pp * lambda_z * 0.5 * |z|^2`` with ``pp = 3*64*64 / state_dim``, averaged over the agents; the decoder has Adam's
coupled L2 weight decay (1e-7), the encoder none; lr 1e-4; early stopping as XSRL (spec 3.7). The encoder is alpha's
architecture with output ``state_dim`` and the decoder omega's, ending in a sigmoid.

Data: ``RAE`` takes uniform random actions from the fixed srl start, episodes 500..531 decisions. ``RAE-explor``
(``rae.explor=true``) starts episodes from the random states the env declares (``offers.random_starts``: its mode,
options such as the episode length, e.g. 250..281 decisions from task-mode initial states) and, where the env's
random starts take a policy, at each step flips one coin for the whole batch: with probability 0.5 all agents take
the *stochastic* action of a ground-truth SAC policy saved by ``xsrl_jax.transfer`` (``rae.explor_policy``),
otherwise uniform random actions (spec 5). In an env with a bump test (``offers.bump``), every random action that
would hit a wall is drawn again (on device, ``lax.while_loop``), as the original's rejection loop.

The run directory has the layout of an XSRL run (``config.json``, ``checkpoints/``, ``metrics.jsonl``,
``summary.json`` with the test-set reconstruction error, spec 5 ``AE_nextObsEval``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

import envs_mjx
from envs_mjx.wrappers import staggered_horizons
from xsrl_jax import cli_config, config, runner, runs, sac, testsets, xsrl
from xsrl_jax import networks as nw
from xsrl_jax.checkpoint import template
from xsrl_jax.config import RAEConfig

EXPLOR_STAGGER = 31
MAX_BUMP_TRIES = 500  # spec 3.1: the original's rejection loop asserts after 500 tries


class RAEError(RuntimeError):
    """A run that cannot go on (NaN loss, incompatible checkpoint, missing exploration policy, ...)."""


def rae_config(cfg: dict, num_envs: int) -> RAEConfig:
    return config.from_dict(RAEConfig, cfg, "rae", {"num_envs": int(num_envs)})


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
    starts = envs_mjx.offers(name).random_starts  # spec 5: the env's random starts and exploration horizon
    if starts is None:
        raise RAEError(f"env {name!r} declares no random starts: RAE-explor needs them")
    for k, v in starts.options:
        options.setdefault(k, v)
    venv = envs_mjx.make(name, mode=starts.mode, num_envs=cfg.num_envs, check_actions=False, **options)
    if starts.mode == "task":  # VecEnv staggers srl horizons only; RAE-explor staggers these too
        venv.horizons = staggered_horizons(venv.config.task_horizon, EXPLOR_STAGGER, cfg.num_envs)
    return venv


def explor_policy(env_name: str, cfg: RAEConfig) -> Callable | None:
    """RAE-explor on envs whose random starts take a policy: the stochastic ground-truth SAC policy
    ``(gt[B, D], key) -> a[B, A]``."""
    if not cfg.explor or not envs_mjx.offers(env_name).random_starts.policy:
        return None
    if not cfg.explor_policy:
        raise RAEError(f"RAE-explor on {env_name} takes half its steps from a ground-truth SAC policy: pass "
                       f"rae.explor_policy=<run dir of `python -m xsrl_jax.transfer env={env_name} "
                       f"repr=ground_truth`>")
    policy, _ = sac.load_policy(cfg.explor_policy, deterministic=False, env_name=env_name, repr_name="ground_truth")
    return policy


def make_step(venv, cfg: RAEConfig, n_stack: int, policy: Callable | None):
    nets = make_nets(cfg, n_stack)
    A = venv.action_size
    has_bump = venv.offers.bump is not None  # no random action hits a wall (spec 5)

    def step(carry: Carry) -> tuple[Carry, dict]:
        key, k_act, k_coin, k_pi, k_bump = jax.random.split(carry.key, 5)
        a = jax.random.uniform(k_act, (cfg.num_envs, A), minval=-1.0, maxval=1.0)
        unresolved = jnp.zeros((), jnp.int32)
        if has_bump:  # spec 3.1/5: uniform actions that would hit a wall are drawn again
            a, _, _, unresolved = xsrl.resample_bumps(
                lambda aa: venv.offers.bump(carry.env_state, aa),
                lambda k: (jax.random.uniform(k, a.shape, minval=-1.0, maxval=1.0), a), a, a, k_bump,
                MAX_BUMP_TRIES)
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
def load_encoder(run_dir: str, env, state_dim: int | None = None, epoch: int | None = None,
                 impl: str | None = None) -> dict:
    """The encoder of an RAE run directory: ``{'encoder', 'params', 'state_dim', 'epoch', 'explor', 'config'}``, its
    convolutions in formulation ``impl`` (None: the run's; the parameters are the same for every impl). Refused
    (:class:`xsrl_jax.runs.ReprError`) if missing, trained on another env, or of another state dimension."""
    cfg = runs.read_config(run_dir, "RAE", "python -m xsrl_jax.rae env=... seed=...")
    if "rae" not in cfg:
        raise runs.ReprError(f"{run_dir!r} is not an RAE run directory (its config.json has no 'rae' "
                             f"section: an XSRL run? use repr=xsrl)")
    runs.check_env(cfg, run_dir, env, "RAE")
    rcfg = rae_config(cfg["rae"], int(cfg["num_envs"]))
    if state_dim is not None and int(state_dim) != rcfg.state_dim:
        raise runs.ReprError(f"RAE run {run_dir!r} has state dimension {rcfg.state_dim}, not the requested "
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


PROGRAMS_KEPT = 4  # configs whose programs a process keeps (as xsrl_jax.train)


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
    cli_config.validate(cfg, None, cli_config.RULES["rae"])  # types and ranges (ConfigError)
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


def register_resolvers() -> None:
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("rae_name"):
        OmegaConf.register_new_resolver("rae_name", lambda explor: "rae_explor" if explor else "rae")


def main() -> None:
    """``python -m xsrl_jax.rae``: checks, refusals, Ctrl-C and the run's log lines in xsrl_jax/cli_config.py;
    with ``seeds=[...]`` / ``rae.explor=[false,true]`` a population (xsrl_jax/population_cli.py)."""
    from envs_mjx import xla_flags
    from xsrl_jax import cli_config  # cli: call site
    from xsrl_jax.checkpoint import CheckpointError

    import sys

    from xsrl_jax import population_cli

    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    if population_cli.wanted("rae", sys.argv[1:]):  # seeds=[...] / rae.explor=[false,true]: one population
        return population_cli.main("rae", sys.argv[1:])
    config.register()
    register_resolvers()
    cli_config.cli("rae", "conf_transfer", "rae", run, checks=cli_config.check_rae, errors=(RAEError, CheckpointError),
                   report=lambda s: print(json.dumps({k: v for k, v in s.items() if k != "loss_history"}, indent=1)))


if __name__ == "__main__":
    main()
