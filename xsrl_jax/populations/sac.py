"""SAC populations: the host loop over the vmapped programs of :mod:`xsrl_jax.populations.sac_programs`
(:func:`train`, as ``brax.training.agents.sac.train`` runs its own), and the driver of transfer runs as populations
(:func:`run`: members grouped by program, each member's run directory written as the solo run's).
"""

from __future__ import annotations

import time
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp

from xsrl_jax import nets as networks
from xsrl_jax.config import SACConfig
from xsrl_jax.errors import ConfigError
from xsrl_jax.populations.members import check_run_dirs
from xsrl_jax.populations.sac_programs import (Programs, eval_summary, make_programs, member, program_key,
                                               seed_key, stack)
from xsrl_jax.training import runner
from xsrl_jax.transfer import run as transfer
from xsrl_jax.transfer.representations import ReprEnv


def train(renv: ReprEnv, scfg: SACConfig, seeds: Sequence[int], frozen: Sequence[Any] | None = None,
          progress_fn: Callable[[int, list[dict]], None] = lambda *a: None, programs: Programs | None = None):
    """Brax SAC on ``renv`` for every member (``seeds[k]``, representation parameters ``frozen[k]``; default: the
    env's own for all), run as ``brax.training.agents.sac.train`` runs (an evaluation before training when
    ``num_evals > 1``, the prefill, then ``num_evals - 1`` epochs each followed by an evaluation).
    ``progress_fn(env_steps, [metrics of member k])`` after each evaluation. Returns ``(programs, state, metrics)``:
    the final population state and each member's last metrics (``sac.train_sac``'s third output)."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("a SAC population needs at least one member (seeds=[...])")
    frozen = [renv.repr.frozen] * len(seeds) if frozen is None else list(frozen)
    if len(frozen) != len(seeds):
        raise ValueError(f"{len(seeds)} seeds but {len(frozen)} representation parameter sets")
    progs = programs or make_programs(renv, scfg)
    fz = stack(frozen)
    state = progs.init(jnp.stack([seed_key(s) for s in seeds]), fz)
    steps, n = progs.steps, len(seeds)
    metrics = [{} for _ in seeds]

    def evaluation(state, env_steps, training_metrics):
        state, ep = progs.evaluate(state, fz)
        ep = jax.device_get(ep)
        out = [eval_summary(member(ep, k), training_metrics[k]) for k in range(n)]
        progress_fn(env_steps, out)
        return state, out

    if scfg.num_evals > 1:
        state, metrics = evaluation(state, 0, [{} for _ in seeds])
    t = time.time()
    state = progs.prefill(state, fz)
    jax.block_until_ready(state.training.env_steps)
    walltime = time.time() - t
    for e in range(steps.evals_after_init):
        t = time.time()
        state, tm = progs.epoch(state, fz)
        tm = jax.device_get(tm)
        dt = time.time() - t
        walltime += dt
        sps = steps.env_steps_per_actor_step * steps.training_steps_per_epoch / dt  # per member, as Brax's
        training = [{"training/sps": sps, "training/walltime": walltime,
                     **{f"training/{k}": float(v[i]) for k, v in tm.items()}} for i in range(n)]
        state, metrics = evaluation(state, int(state.training.env_steps.to_numpy()[0]), training)
    return progs, state, metrics


# ------------------------------------------------------------------------------------------------ the CLI
def member_transfer_config(cfg: dict) -> dict:
    """A transfer config with its representation's ``impl`` (pixel representations) as a population's member takes
    it (:func:`xsrl_jax.nets.members_impl`); other configs unchanged."""
    if "impl" not in (cfg.get("repr") or {}):
        return cfg
    return {**cfg, "repr": {**cfg["repr"], "impl": networks.members_impl(cfg["repr"]["impl"] or "auto")}}


def groups(trs: Sequence[Any]) -> list[list[int]]:
    """Indices of the transfer runs that share a population: same SAC settings, final episodes and program."""
    out: dict[tuple, list[int]] = {}
    for i, tr in enumerate(trs):
        key = (repr(tr.scfg), tr.final_episodes, program_key(tr.renv))
        out.setdefault(key, []).append(i)
    return list(out.values())


def run(cfgs: list[dict]) -> list[dict]:
    """The transfer runs of the resolved ``xsrl_jax.transfer`` configs ``cfgs`` as populations (one per group of
    :func:`groups`), each member's run directory written as the solo run's; returns their result.json contents."""
    check_run_dirs(cfgs, ConfigError)
    runner.setup(cfgs[0])
    trs = [transfer.TransferRun(member_transfer_config(c)) for c in cfgs]  # every refusal before anything is written
    results: list[dict | None] = [None] * len(trs)
    for idx in groups(trs):
        for i, r in zip(idx, _run_group([trs[i] for i in idx])):
            results[i] = r
    return results


def _run_group(trs: list) -> list[dict]:
    tr0 = trs[0]
    progs = make_programs(tr0.renv, tr0.scfg, tr0.final_episodes)
    seeds, frozen = [tr.seed for tr in trs], [tr.rep.frozen for tr in trs]
    echo = bool(tr0.cfg.get("progress", True))
    for tr in trs:
        tr.open()

    def progress(step: int, metrics: list[dict]) -> None:
        rows = [tr.progress(step, m, echo=False) for tr, m in zip(trs, metrics)]
        if echo:
            scores = " ".join(f"{r['eval/score']:.2f}" for r in rows)
            print(f"[transfer] {len(trs)} members, env steps {step}: scores {scores}", flush=True)

    try:
        t0 = time.perf_counter()
        _, state, _ = train(tr0.renv, tr0.scfg, seeds, frozen, progress, programs=progs)
        train_time = time.perf_counter() - t0
        finals = [tr.last_evaluation() for tr in trs]
        if any(f is None for f in finals):
            keys = jnp.stack([jax.random.PRNGKey(s + 10_000) for s in seeds])
            ep = jax.device_get(progs.final_evaluate(state, stack(frozen), keys))
            finals = [tr.final_of({"score": e["episode_metrics"]["score"], "reward": e["episode_metrics"]["reward"]})
                      for tr, e in ((tr, member(ep, k)) for k, tr in enumerate(trs))]
        eval_time = time.perf_counter() - t0 - train_time
        params = jax.device_get((state.training.normalizer_params, state.training.policy_params))
        return [tr.finish(member(params, k), finals[k], train_time, eval_time, population_size=len(trs),
                          population_index=k) for k, tr in enumerate(trs)]
    finally:
        for tr in trs:
            tr.close()
