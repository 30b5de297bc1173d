"""Populations: many independent XSRL runs (members = seeds x variants) as one jitted program.

A population carry is the solo :class:`xsrl_jax.algos.xsrl_epoch.Carry` with a leading member axis on every leaf
(parameters, optimiser states, env states, recurrent states, keys). One population epoch is ``jax.vmap`` of the solo
epoch (:func:`xsrl_jax.algos.xsrl_epoch.make_epoch`) under one ``jax.jit``; member k's initial carry is, bit for bit,
the one a solo run seeded ``seed_k`` starts from, so member k follows the solo run of its seed: to float32 rounding
where both compute the same formulas (vmap batches the members' ops, whose sums run in another order;
tests/test_population.py states the bounds). On CPU, ``impl="auto"`` means every convolution as a matmul in a population
(:func:`xsrl_jax.nets.members_impl`: vmapped convolutions become XLA CPU's slow grouped ones) but XLA's convolution for
some layers in a solo run; there the losses agree as closely, the networks to ~1e-3 after an epoch.

Members share a program when their configs differ only in data: the seed and the :data:`HYPER` fields of
``XSRLConfig`` (learning rates, the state noise of s_0, the reset rule's margin), which enter the epoch as traced
per-member scalars. Every other field fixes the program's structure (shapes: ``n_policies``, ``state_dim``,
``num_envs``; schedules: ``epoch_steps``, ``pi_batch_size``, ``min_pi_update``; Python branches: ``algo``,
``auto_entropy``, and whether ``w_inverse`` / ``w_lpb`` / ``w_entropy`` are > 0), so xsrl, xsrl_maxent and
xsrl_random are separate programs: :func:`groups` splits a list of configs into groups of one program each.

Inactive members (stopped early, or whose epoch produced a NaN) are frozen: their carry leaves are selected back
after the vmapped epoch (under ``vmap`` a ``lax.cond`` on a per-member predicate lowers to the same select with
both branches computed, so it saves nothing). :func:`member` / :func:`stack` convert between a population carry
and solo carries, which are checkpointed with the solo layout (one ``Checkpointer`` per member run directory).

The driver :func:`run` trains a list of solo training configs as populations and writes each member's run
directory as ``xsrl_jax.train`` would (:func:`run_group`, :class:`Member`: the loop and the run directories every
population shares; RAE's programs: ``xsrl_jax.populations.rae``). The CLI (``xsrl_jax.cli.population``):

    python -m xsrl_jax.train env=pendulum seeds=[0,1] preset=quick [algos=[xsrl,xsrl_random]] [key=value ...]
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from xsrl_jax.training import host
from xsrl_jax import nets as networks
from xsrl_jax.training import runner
from xsrl_jax.training import runs
from xsrl_jax.training import train_xsrl as train
from xsrl_jax.algos import xsrl
from xsrl_jax.algos import xsrl_epoch as scan
from xsrl_jax.training.checkpoint import template
from xsrl_jax.config import PROGRAMS_KEPT
from xsrl_jax.populations.members import check_run_dirs
from xsrl_jax.training.runlog import Progress

# XSRLConfig fields that are plain numbers inside the epoch (never a shape, a schedule or a Python branch)
HYPER = ("lr", "lr_explor", "lr_temp", "state_noise", "reset_margin")


def structure(cfg: xsrl.XSRLConfig) -> xsrl.XSRLConfig:
    """``cfg`` with its :data:`HYPER` fields at their defaults: configs with equal structure share a program."""
    default = xsrl.XSRLConfig()
    return dataclasses.replace(cfg, **{f: getattr(default, f) for f in HYPER})


def varying(cfgs: list[xsrl.XSRLConfig]) -> tuple[str, ...]:
    """The :data:`HYPER` fields whose values differ among ``cfgs`` (those go on the member axis)."""
    return tuple(f for f in HYPER if len({getattr(c, f) for c in cfgs}) > 1)


def groups(cfgs: list[xsrl.XSRLConfig]) -> list[list[int]]:
    """Indices of ``cfgs`` grouped by program structure (first-seen order)."""
    out: dict[xsrl.XSRLConfig, list[int]] = {}
    for i, c in enumerate(cfgs):
        out.setdefault(structure(c), []).append(i)
    return list(out.values())


def hyper_arrays(cfgs: list[xsrl.XSRLConfig]) -> dict[str, jax.Array]:
    """float32[M] per varying :data:`HYPER` field: the per-member data argument of the population epoch."""
    return {f: jnp.asarray([getattr(c, f) for c in cfgs], jnp.float32) for f in varying(cfgs)}


# ------------------------------------------------------------------------------------------- carries
def member(pop, k: int):
    """Member ``k``'s solo carry (every leaf's entry ``k`` of the member axis)."""
    return _take(pop, jnp.asarray(k, jnp.int32))


@jax.jit
def _take(pop, k):
    return jax.tree.map(lambda x: x[k], pop)


def stack(carries: list) -> Any:
    """The population carry of solo carries (inverse of :func:`member`)."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *carries)


@jax.jit
def put(pop, k, solo):
    """``pop`` with member ``k`` replaced by the solo carry ``solo``."""
    return jax.tree.map(lambda p, s: p.at[k].set(s), pop, solo)


def bytes_per_member(pop) -> int:
    """Device bytes of one member's share of the population carry."""
    leaves = jax.tree.leaves(pop)
    return sum(x.nbytes for x in leaves) // leaves[0].shape[0]


def freeze(keep: jax.Array, new, old):
    """Per leaf: member k of ``new`` where ``keep[k]``, else of ``old``."""
    return jax.tree.map(lambda n, o: jnp.where(keep.reshape((-1,) + (1,) * (n.ndim - 1)), n, o), new, old)


# ------------------------------------------------------------------------------------------- programs
def vmap_epoch(solo_epoch: Callable[[Any, dict], tuple[Any, dict]], loss: Callable[[dict], jax.Array]) -> Callable:
    """The population epoch ``(pop, active: bool[M], hyper) -> (pop, logs, finite: bool[M])`` of a solo epoch
    ``(carry, hyper_k) -> (carry, logs)`` (``hyper_k``: member k's entries of ``hyper``, a dict of [M] arrays).

    ``finite[k]``: every training loss of member k's epoch (``loss(logs)``) is finite. Member k's carry advances
    only where ``active[k] & finite[k]``; otherwise it stays as it was (a NaN epoch is dropped, as a solo run
    keeps its last good state). ``logs`` have the member axis first; a frozen member's logs are those of the
    epoch it did not keep. Not jitted (see :class:`Group`)."""
    def epoch(pop, active, hyper):
        new, logs = jax.vmap(solo_epoch)(pop, hyper)
        losses = loss(logs)
        finite = jnp.all(jnp.isfinite(losses.reshape(losses.shape[0], -1)), axis=1)
        return freeze(active & finite, new, pop), logs, finite

    return epoch


def members_config(cfg):
    """``cfg`` (an ``XSRLConfig`` or ``RAEConfig``) with the networks' ``impl`` of a program vmapped over members
    (:func:`xsrl_jax.nets.members_impl`)."""
    return dataclasses.replace(cfg, impl=networks.members_impl(cfg.impl))


def xsrl_epoch(venv, cfg: xsrl.XSRLConfig, spec: xsrl.Spec) -> Callable:
    """The population epoch of XSRL members with structure ``cfg`` (their :data:`HYPER` fields traced; the networks'
    ``impl`` as :func:`members_config` gives it)."""
    cfg = members_config(cfg)

    def solo(carry, hyper):
        c = dataclasses.replace(cfg, **hyper) if hyper else cfg
        return scan.make_epoch(venv, c, spec)(carry)

    return vmap_epoch(solo, lambda logs: logs["steps"]["loss_next_obs"])


@dataclasses.dataclass(frozen=True)
class Group:
    """The jitted programs of one population group (members of one program structure) on a JAX env.

    ``init(keys[M]) -> pop``: the solo init of each member key (the solo programs ``learner`` and ``start`` of
    ``train.programs``), stacked; ``epoch(pop, active, hyper) -> (pop, logs, finite)``: :func:`xsrl_epoch` under
    one jit, ``pop`` donated.

    (The init is not vmapped: a vmapped init gives the same bits but is a program of its own, ~2 minutes to compile
    on a 2-core CPU, against M calls of the solo programs, which a solo run of the config has compiled already.)"""

    venv: Any
    cfg: xsrl.XSRLConfig
    spec: xsrl.Spec
    learner: Callable
    start: Callable
    epoch: Callable

    def init(self, keys: jax.Array):
        return stack([self.start(*self.learner(k)) for k in keys])


def xsrl_group(progs, cfg: xsrl.XSRLConfig) -> Group:
    """The group of the solo programs ``progs`` (``train.programs(env_cfg, cfg)``); ``cfg``: any member's config
    (its varying :data:`HYPER` fields are overridden by the epoch's ``hyper``)."""
    venv = progs.venv
    spec = xsrl.Spec(n_stack=venv.config.n_stack, action_dim=venv.action_size, image_size=venv.config.image_size)
    return Group(venv=venv, cfg=cfg, spec=spec, learner=progs.learner, start=progs.start,
                 epoch=jax.jit(xsrl_epoch(venv, cfg, spec), donate_argnums=0))


def seed_keys(seeds) -> jax.Array:
    """Member keys: member k's is the key of a solo run seeded ``seeds[k]`` (``PRNGKey(seed)``)."""
    return jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])

# ------------------------------------------------------------------------------------------- the driver


@functools.lru_cache(maxsize=PROGRAMS_KEPT)
def _group(env_json: str, xcfg: xsrl.XSRLConfig) -> Group:
    return xsrl_group(train.programs(json.loads(env_json), xcfg), xcfg)


def group_programs(env_cfg: dict, xcfg: xsrl.XSRLConfig) -> Group:
    """The :class:`Group` of a JAX env config and a member config, built once per process (as ``train.programs``;
    the env is the solo programs' env)."""
    return _group(json.dumps(env_cfg, sort_keys=True, default=str), xcfg)


class Member:
    """Member k's run directory, kept as a solo run keeps it (:class:`xsrl_jax.training.runner.RunDir` and the solo run's
    :class:`xsrl_jax.training.runner.Algorithm`; XSRL: config.json, metrics.jsonl and TensorBoard, images, videos, visit
    maps and end detection, one Orbax checkpoint per epoch with the solo layout and meta, summary.json).

    ``algo_cfg``: the member's algorithm config (``XSRLConfig``, ``RAEConfig``: its ``epoch_steps``); the
    ``fingerprint`` and ``error_cls`` are the solo run's. The resume decision (from the checkpoint meta alone) comes
    at construction, before anything is written for any member."""

    def __init__(self, cfg: dict, algo_cfg, fingerprint: dict | None = None, error_cls=train.TrainingError):
        self.cfg, self.xcfg = cfg, algo_cfg
        self.run_dir = cfg["run_dir"]
        if fingerprint is None:  # XSRL's (train.run)
            fingerprint = {"env": cfg["env"], "algo": cfg["algo"], "num_envs": int(cfg["num_envs"]),
                           "seed": int(cfg["seed"])}
        self.rd = runner.RunDir(cfg, fingerprint, error_cls)
        self.resume_step = self.rd.resume_step
        self.max_epochs, self.max_steps = runner.epoch_budget(cfg, algo_cfg.epoch_steps)
        self.stopped: str | None = None
        self.summary: dict[str, Any] | None = None
        self.extra_summary: dict[str, Any] = {}
        self.algo: runner.Algorithm | None = None

    @property
    def epoch(self) -> int:
        return self.rd.epoch

    def open(self, algo: runner.Algorithm, solo_template) -> Any:
        """Restores the checkpoint to resume (into ``solo_template``), writes config.json and opens the logs.
        Returns the restored solo carry, or None for a fresh start."""
        self.algo = algo
        self.rd.steps_per_epoch = self.xcfg.epoch_steps
        carry, meta = self.rd.start(solo_template)
        if meta is not None:
            self.algo.restored(carry, meta)
        self.stopped = self._done()
        return None if meta is None else carry

    def _done(self) -> str | None:
        """Why a restored member is already finished (None: it trains on)."""
        rd = self.rd
        if rd.epoch >= self.max_epochs:
            return "max_steps" if self.max_steps and rd.epoch * rd.steps_per_epoch >= self.max_steps \
                else "max_epochs"
        if rd.early_stopping and rd.stopper.counter >= rd.stopper.patience:
            return "early_stopping"
        return self.algo.stop_reason()

    def record(self, carry, logs: dict, dt: float, members: int) -> str | None:
        """The bookkeeping of one kept epoch of this member (a solo run's, :func:`xsrl_jax.training.runner.record_epoch`);
        returns why it stops, or None."""
        reason = runner.record_epoch(self.cfg, self.algo, self.rd, carry, logs, dt, self.max_steps,
                                     extra={"population/members_training": float(members)})
        if reason is None and self.rd.epoch >= self.max_epochs:
            reason = "max_epochs"
        return reason

    def nan(self, logs: dict) -> None:
        """A NaN/inf loss in this member's epoch: the member stops, its last good checkpoint kept (no summary.json,
        as a solo run that stops on a NaN)."""
        msg = f"{self.run_dir}: " + runner.nan_message(self.algo, self.rd, np.asarray(self.algo.losses(logs)))
        print(msg, flush=True)
        self.stopped = "nan"
        self.summary = {"run_dir": self.run_dir, "stopped": "nan", "error": msg, "epochs": self.rd.epoch,
                        "steps": self.rd.epoch * self.rd.steps_per_epoch}
        self.close()

    def finish(self, carry) -> dict:
        """summary.json (as a solo run's) of a member that stopped with ``carry`` as its last state."""
        summary = {"run_dir": self.run_dir, "stopped": self.stopped, **self.extra_summary, **self.algo.summary()}
        if self.rd.epoch:
            summary[f"test_{self.algo.eval_name}"] = float(self.algo.evaluate(carry))
        self.close()
        self.summary = self.rd.write_summary(summary)
        return self.summary

    def close(self) -> None:
        self.rd.close()


def check_members(cfgs: list[dict], host_envs=()) -> None:
    """The refusals every population shares: no member, a host env, several devices, a shared run_dir."""
    for c in cfgs:
        if c["env"]["name"] in host_envs:
            raise ValueError(f"env {c['env']['name']!r} steps on the host: populations run on the JAX envs "
                             f"{[n for n in runs.env_names() if n not in host_envs]}")
        if str(c.get("devices", 1)) != "1":
            raise ValueError(f"devices={c.get('devices')}: a population runs on one device")
    check_run_dirs(cfgs, ValueError)


def drive(members: list[Member], by_key: dict[Any, list[int]], run_group: Callable[[list[Member]], None]) -> list:
    """Runs each group of ``members`` (indices ``by_key``'s values) with ``run_group``, one after another; closes
    every member's run directory at the end; returns each member's summary."""
    try:
        for idx in by_key.values():
            run_group([members[i] for i in idx])
    finally:
        for m in members:
            m.close()
    return [m.summary for m in members]


def run(cfgs: list[dict]) -> list[dict]:
    """Trains the solo training configs ``cfgs`` (resolved ``xsrl_jax.train`` configs; JAX envs) as populations, one
    per program structure and env, one after another; returns each member's summary, in the order of ``cfgs``.

    A member stops as its solo run would (early stopping, max_steps/max_epochs, stop_at_end); a stopped member is
    frozen and the group's program runs until every member stopped. A NaN in a member stops that member only (its
    summary says ``stopped: nan``). ``resume=true`` resumes every member from its own last checkpoint."""
    if cfgs:
        runner.setup(cfgs[0])
    check_members(cfgs, host.HOST_ENVS)
    xcfgs = [runs.algo_config(c["algo"], int(c["num_envs"])) for c in cfgs]
    members = [Member(c, x) for c, x in zip(cfgs, xcfgs)]  # every refusal before anything is written
    by_key: dict[tuple, list[int]] = {}
    for i, (c, x) in enumerate(zip(cfgs, xcfgs)):
        by_key.setdefault((json.dumps(c["env"], sort_keys=True, default=str), structure(x)), []).append(i)
    return drive(members, by_key, _xsrl_group)


def _xsrl_group(members: list[Member]) -> None:
    cfg0, xcfg0 = members[0].cfg, members[0].xcfg
    progs = train.programs(cfg0["env"], xcfg0)
    g = group_programs(cfg0["env"], xcfg0)
    run_group(members, g, progs.init, lambda m: train.XSRLAlgorithm(m.cfg, m.xcfg, progs),
              hyper_arrays([m.xcfg for m in members]))


def run_group(members: list[Member], g, solo_init: Callable, algo_of: Callable[[Member], runner.Algorithm],
              hyper: dict) -> None:
    """Trains ``members`` (one program structure) with the programs ``g`` (``init(keys) -> pop``, ``epoch(pop,
    active, hyper) -> (pop, logs, finite)``) until every member stopped; ``solo_init``: the solo init (a resume's
    restore target is its traced template); ``algo_of(member)``: the member's solo :class:`runner.Algorithm`."""
    cfg0 = members[0].cfg
    keys = seed_keys([m.cfg["seed"] for m in members])
    fresh = [m.resume_step is None for m in members]
    # a resume restores every leaf: its targets are traced, not computed
    pop = g.init(keys) if any(fresh) else template(g.init, keys)
    solo_template = None if all(fresh) else template(solo_init, keys[0])
    deadlines = [m.rd.deadline for m in members if m.rd.deadline is not None]
    for m in members:  # one wall-clock budget for the group (max_time_s): its members stop after the same epoch
        m.rd.deadline = min(deadlines) if deadlines else None
    for k, m in enumerate(members):
        restored = m.open(algo_of(m), solo_template)
        if restored is not None:
            pop = put(pop, k, restored)
    for k, m in enumerate(members):
        if m.stopped:
            m.finish(member(pop, k))
    active = np.array([m.stopped is None for m in members])
    spe = members[0].xcfg.epoch_steps
    total = max(m.max_epochs - m.epoch for m in members)
    progress = Progress(total=total * spe, disable=not cfg0.get("progress", True))
    try:
        while active.any():
            t0 = time.perf_counter()
            pop, logs, finite = g.epoch(pop, jnp.asarray(active), hyper)
            logs, finite = jax.device_get((logs, finite))
            dt = time.perf_counter() - t0
            n = int(active.sum())
            for k in np.flatnonzero(active):
                m, logs_k = members[k], jax.tree.map(lambda x: x[k], logs)
                if not finite[k]:
                    m.nan(logs_k)
                    active[k] = False
                    continue
                carry = member(pop, k)
                m.stopped = m.record(carry, logs_k, dt, n)
                if m.stopped:
                    m.finish(carry)
                    active[k] = False
            progress.update(spe, members=int(active.sum()))
    finally:
        progress.close()
