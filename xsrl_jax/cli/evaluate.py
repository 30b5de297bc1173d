"""The evaluation CLI: a run's test-set next-frame error and the probe table of its representation.

    python -m xsrl_jax.evaluate run_dir=runs/pendulum_xsrl_s0 [epoch=N]

Writes ``eval.json`` (XSRL: the next-frame error on the env's test set) and ``probes.json`` (held-out ridge R^2 per
ground-truth component, GTC, KNN-MSE of the run's representation and of the reference rows: its untrained phi, a
random network, the ground truth, open-loop time). The test sets, the error and the probes are
:mod:`xsrl_jax.eval.testsets`' (re-exported here); exit statuses and Ctrl-C as every command's.
"""

from __future__ import annotations

import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from envs_mjx import xla_flags
from xsrl_jax.cli import command
from xsrl_jax.errors import CheckpointError
from xsrl_jax.training import train_rae
from xsrl_jax.training import compile_cache
from xsrl_jax.eval import probes
from xsrl_jax.transfer import representations
from xsrl_jax.training import runs
from xsrl_jax.transfer import run as transfer
from xsrl_jax.algos import xsrl
from xsrl_jax.algos import xsrl_epoch
from xsrl_jax.eval.testsets import (NOT_IN_TESTSET, TESTSET_SEED, bind_testset, probe_codes, probeset_of,  # noqa: F401
                               encoder_codes, epoch_probes, epoch_probes_encoder, jit_on_testset,
                               load_or_make_probeset, load_or_make_testset, make_testset, measure_names,
                               next_frame_error, probe_encoder, probe_xsrl, xsrl_states)


def probe_references(probeset: dict, env, state_dim: int, key: jax.Array | None = None) -> dict[str, dict]:
    """The reference rows of a probe table: the ground truth itself (the ceiling), open-loop time (the decision
    index in the rollout, the floor) and a random network (``xsrl_jax.transfer.representations.random_network_repr`` of ``env``,
    frozen random weights, output ``state_dim``)."""
    rep = representations.random_network_repr(env, state_dim, key=key)
    codes = jax.jit(lambda frozen, obs: jax.vmap(lambda p: rep.reset(frozen, {"pixels": p}, None)[0])(obs))
    # the weights an argument, not constants for XLA to fold
    Z = np.stack([np.asarray(codes(rep.frozen, jnp.asarray(o))) for o in probeset["observations"]])
    R, n = probeset["measures"].shape[:2]
    t = np.tile(np.arange(n, dtype=np.float64), (R, 1))[..., None]
    return {"random network": probe_codes(Z, probeset), "ground truth": probe_codes(probeset["measures"], probeset),
            "open-loop": probe_codes(t, probeset)}


def evaluate_run(run_dir: str, epoch: int | None = None) -> dict:
    """Restores a run's checkpoint; writes ``eval.json`` (XSRL: the test-set next-frame error) and ``probes.json``
    (the probes of the run's representation and of the reference rows, :func:`probe_references`). Returns
    eval.json's content with ``probes`` (label -> :func:`xsrl_jax.eval.probes.probe` result) added."""
    cfg = runs.read_config(run_dir)
    compile_cache.enable(cfg.get("compile_cache"))
    if "rae" in cfg:
        out, reps = _evaluate_rae(run_dir, cfg, epoch)
    else:
        out, reps = _evaluate_xsrl(run_dir, cfg, epoch)
        runs.write_json(os.path.join(run_dir, "eval.json"), out)
    split = next(iter(reps.values()))["split"]
    report = {"run_dir": run_dir, "epoch": out["epoch"], "testset": out["testset"], "split": split,
              "components": list(next(iter(reps.values()))["components"]), "representations": reps}
    runs.write_json(os.path.join(run_dir, "probes.json"), report)
    return {**out, "probes": reps}


def _evaluate_xsrl(run_dir: str, cfg: dict, epoch: int | None) -> tuple[dict, dict]:
    run = runs.load_xsrl(run_dir, epoch)
    xcfg, spec = run.xcfg, run.spec
    ts_name, ts_options = run.testset
    testset = load_or_make_testset(ts_name, cfg.get("testset_dir", "runs/testsets"), ts_options)
    err = next_frame_error(xsrl.make_nets(xcfg, spec), run.carry.xsrl.phi, run.carry.xsrl.omega, testset,
                           spec.n_stack)
    out = {"run_dir": run_dir, "epoch": run.epoch, "test_next_frame_error": float(err),
           "transitions": int(testset["actions"].shape[0] - 1), "testset": ts_name}
    pixel_env = envs_mjx.make(ts_name, mode="srl", check_actions=False, **ts_options)
    untrained = jax.jit(lambda k: xsrl_epoch.init_learner(xcfg, spec, k))(jax.random.PRNGKey(int(cfg["seed"])))[0].phi
    ps = probeset_of(cfg, ts_name, ts_options)
    reps = {transfer.LABELS.get(xcfg.algo, xcfg.algo): probe_xsrl(xcfg, spec, run.carry.xsrl.phi, ps),
            "untrained phi": probe_xsrl(xcfg, spec, untrained, ps), **probe_references(ps, pixel_env, xcfg.state_dim)}
    return out, reps


def _evaluate_rae(run_dir: str, cfg: dict, epoch: int | None) -> tuple[dict, dict]:
    name, options = cfg["env"]["name"], dict(cfg["env"].get("options") or {})
    env = envs_mjx.make(name, mode="srl", check_actions=False, **options)
    loaded = train_rae.load_encoder(run_dir, env, epoch=epoch)
    ps = probeset_of(cfg, name, options)
    out = {"run_dir": run_dir, "epoch": loaded["epoch"], "testset": name}
    label = transfer.LABELS["rae_explor" if loaded["explor"] else "rae"]
    reps = {label: probe_encoder(loaded["encoder"], loaded["params"], ps),
            **probe_references(ps, env, loaded["state_dim"])}
    return out, reps


def main(argv: list[str] | None = None) -> None:
    """``python -m xsrl_jax.evaluate run_dir=DIR [epoch=N]``; exit statuses and Ctrl-C as every command's
    (:mod:`xsrl_jax.cli.command`): a bad argument is refused (2), a missing run or checkpoint fails (1)."""
    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    argv = sys.argv[1:] if argv is None else argv
    usage = "usage: python -m xsrl_jax.evaluate run_dir=DIR [epoch=N]"
    args = dict(a.split("=", 1) for a in argv if "=" in a)
    unknown = sorted(set(args) - {"run_dir", "epoch"}) + [a for a in argv if "=" not in a]
    if unknown or "run_dir" not in args:
        command.fail(f"error: {usage}; got {argv}", command.REFUSED)
    if "epoch" in args and not args["epoch"].isdigit():
        command.fail(f"error: epoch={args['epoch']!r} is not valid: epoch takes an integer >= 0 ({usage})",
                     command.REFUSED)
    epoch = int(args["epoch"]) if "epoch" in args else None
    # one line, no traceback, for a missing run or checkpoint
    out = command.run_command(lambda _: evaluate_run(args["run_dir"], epoch), {},
                              (FileNotFoundError, CheckpointError, runs.ReprError))
    reps = out.pop("probes")
    print(json.dumps(out, indent=1))
    split = next(iter(reps.values()))["split"]
    print(f"\nprobes on the {out['testset']} probe set (ridge R^2 held out by {split['by']}: {split['test']} test / "
          f"{split['train']} train states; GTC; KNN-MSE k={probes.KNN_K}) -> "
          f"{os.path.join(args['run_dir'], 'probes.json')}")
    print(probes.table(reps))
