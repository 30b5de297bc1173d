"""RAE populations: many independent RAE runs (members = seeds, x ``rae.explor`` variants) as one jitted program.

As XSRL's (:mod:`xsrl_jax.populations.xsrl`): the population carry is the solo :class:`xsrl_jax.algos.rae.Carry` with a
leading member axis on every leaf (encoder, decoder, their Adam states, env states, keys); one population epoch is
``jax.vmap`` of the solo epoch (:func:`xsrl_jax.algos.rae.make_epoch`) under one ``jax.jit``, inactive members selected
back (:func:`xsrl_jax.populations.xsrl.vmap_epoch`); member k starts from the solo run's initial carry of its seed, bit
for bit, and follows the solo run to float32 rounding (vmap batches the members' ops, which sum in another order; on
CPU, as XSRL's, with every convolution as a matmul: ``xsrl_jax.nets.members_impl``; tests/test_population.py states the
bounds).

Members share a program when their ``rae`` configs are equal (only the seed differs): ``rae.explor`` true and false
change the env (fixed srl start against the env's random starts and horizons) and the actions (the ground-truth
policy's half), so each is its own program; they run one after another in the process. Each member writes the run
directory a solo ``python -m xsrl_jax.rae ... seed=k`` writes (config.json, metrics.jsonl, TensorBoard, images,
one checkpoint per epoch with the solo layout and meta, summary.json with ``explor`` and the test-set
reconstruction error), so ``xsrl_jax.evaluate`` and ``xsrl_jax.transfer repr=rae`` read it unchanged.

    python -m xsrl_jax.rae env=pendulum seeds=[0,1,2] [rae.explor=[false,true]] [key=value ...]
"""

from __future__ import annotations

import dataclasses
import functools
import json
from typing import Callable

import jax

from xsrl_jax.algos import rae
from xsrl_jax.training import train_rae
from xsrl_jax.populations import xsrl as population
from xsrl_jax.training import runner
from xsrl_jax.config import PROGRAMS_KEPT, RAEConfig


def rae_epoch(venv, cfg, n_stack: int, policy=None) -> Callable:
    """The population epoch of RAE members (``xsrl_jax.rae``) of one config (``explor`` true and false change the
    env and the actions taken: separate programs); only the seed differs."""
    epoch = rae.make_epoch(venv, population.members_config(cfg), n_stack, policy)
    return population.vmap_epoch(lambda carry, hyper: epoch(carry), lambda logs: logs["loss"])


@dataclasses.dataclass(frozen=True)
class Group:
    """The jitted programs of one RAE population group: ``init(keys[M]) -> pop`` (the solo jitted init of each member
    key, stacked) and ``epoch(pop, active, hyper) -> (pop, logs, finite)`` (:func:`rae_epoch` under one jit,
    ``pop`` donated)."""

    progs: train_rae.Programs
    epoch: object

    def init(self, keys: jax.Array):
        return population.stack([self.progs.init(k) for k in keys])


@functools.lru_cache(maxsize=PROGRAMS_KEPT)
def _group(env_json: str, rcfg: RAEConfig) -> Group:
    progs = train_rae.programs(json.loads(env_json), rcfg)
    epoch = rae_epoch(progs.venv, rcfg, progs.venv.config.n_stack, progs.policy)
    return Group(progs=progs, epoch=jax.jit(epoch, donate_argnums=0))


def group_programs(env_cfg: dict, rcfg: RAEConfig) -> Group:
    """The :class:`Group` of an env config and an RAE config, built once per process (the solo programs' env)."""
    return _group(json.dumps(env_cfg, sort_keys=True, default=str), rcfg)


def run(cfgs: list[dict]) -> list[dict]:
    """Trains the solo RAE configs ``cfgs`` (resolved ``xsrl_jax.rae`` configs) as populations, one per RAE config
    and env, one after another; returns each member's summary in the order of ``cfgs``. Stopping, freezing, NaN and
    resume per member as :func:`xsrl_jax.populations.xsrl.run`."""
    if cfgs:
        runner.setup(cfgs[0])
    population.check_members(cfgs)
    rcfgs = [rae.rae_config(c["rae"], int(c["num_envs"])) for c in cfgs]
    for c, r in zip(cfgs, rcfgs):  # the envs and exploration policies (a missing policy is refused here)
        train_rae.programs(c["env"], r)
    members = [population.Member(c, r, train_rae.fingerprint(c, r), rae.RAEError) for c, r in zip(cfgs, rcfgs)]
    by_key: dict[tuple, list[int]] = {}
    for i, (c, r) in enumerate(zip(cfgs, rcfgs)):
        by_key.setdefault((json.dumps(c["env"], sort_keys=True, default=str), r), []).append(i)
    return population.drive(members, by_key, _run_group)


def _run_group(members: list[population.Member]) -> None:
    cfg0, rcfg0 = members[0].cfg, members[0].xcfg
    g = group_programs(cfg0["env"], rcfg0)
    for m in members:
        m.extra_summary = {"explor": m.xcfg.explor}
    population.run_group(members, g, g.progs.raw_init, lambda m: train_rae.RAEAlgorithm(m.cfg, m.xcfg, g.progs), {})
