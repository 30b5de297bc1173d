"""The training CLI: smoke run, kill and resume bit-for-bit, bad configs, NaN stop, evaluation (CPU)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys

import jax
import numpy as np
import pytest

from conftest import XSRL_SMALL, run_leaves, xsrl_config
from xsrl_jax.cli import evaluate
from xsrl_jax.training import runs
from xsrl_jax.training import train_xsrl as train
from xsrl_jax.training.checkpoint import Checkpointer, CheckpointError
from xsrl_jax.training.runlog import read_metrics

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TESTSETS = os.environ["XSRL_TEST_TESTSETS"]  # conftest.py: one per test session
def _cli(args, run_dir, check=True, timeout=900):
    cmd = [sys.executable, "-m", "xsrl_jax.train", f"run_dir={run_dir}", f"testset_dir={TESTSETS}", *args]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    if check and p.returncode != 0:
        raise AssertionError(f"{cmd} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return p


def test_cli_quick_preset_smoke(quick_run, tmp_path):
    """The quick preset through the training CLI (conftest.py's run, its first epochs), then the evaluation CLI."""
    run_dir = tmp_path / "quick"
    shutil.copytree(quick_run, run_dir)  # the evaluation writes into the run directory
    epochs = json.load(open(run_dir / "config.json"))["max_epochs"]
    metrics = read_metrics(str(run_dir))
    assert epochs == 2 and [m["step"] for m in metrics] == [256, 512]  # max_epochs=2 over the preset's 3
    for k in ("train/loss_next_obs", "test/next_frame_error", "pi/loss_inverse", "pi/r_lpb1", "pi/temperature",
              "pi/entropy1", "steps_per_s", "pi/R_pi2"):
        assert all(np.isfinite(m[k]) for m in metrics), k
    assert os.path.exists(run_dir / "config.json") and os.path.exists(run_dir / "summary.json")
    assert json.load(open(run_dir / "summary.json"))["epochs"] == epochs
    assert Checkpointer(str(run_dir / "checkpoints")).latest_step() == epochs
    assert any(f.startswith("reconstruction") for f in os.listdir(run_dir / "images"))
    # evaluation CLI on the run
    out = subprocess.run([sys.executable, "-m", "xsrl_jax.evaluate", f"run_dir={run_dir}"], cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.load(open(run_dir / "eval.json"))
    assert res["epoch"] == epochs and np.isclose(res["test_next_frame_error"], metrics[-1]["test/next_frame_error"],
                                                 rtol=1e-4)


def _not_called(*args, **kwargs):
    raise AssertionError("the carry was built before the resume check")


def test_same_seed_same_losses_and_kill_resume_is_bit_for_bit(tmp_path, monkeypatch, lowered, checkpoint_wait):
    full, killed = tmp_path / "full", tmp_path / "killed"
    summary = train.run(xsrl_config(full, XSRL_SMALL + ["max_epochs=2"]))
    assert summary["epochs"] == 2
    # the same run again, killed (SIGKILL) once its first checkpoint is written, then resumed
    cmd = [sys.executable, "-m", "xsrl_jax.train", f"run_dir={killed}", f"testset_dir={TESTSETS}",
           *XSRL_SMALL, "max_epochs=4"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ck = killed / "checkpoints"
    checkpoint_wait(proc, killed, poll=0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert Checkpointer(str(ck)).latest_step() >= 1
    with monkeypatch.context() as m:  # refusals come from the checkpoint's meta, before anything is built
        m.setattr(train.Programs, "init", _not_called)  # also on the cached programs of the run above
        with pytest.raises(train.TrainingError, match="resume=true"):
            train.run(xsrl_config(killed, XSRL_SMALL + ["max_epochs=2"]))
        with pytest.raises(CheckpointError, match="refusing to resume"):
            train.run(xsrl_config(killed, XSRL_SMALL + ["max_epochs=3", "resume=true", "seed=1"]))
    assert json.load(open(killed / "config.json"))["seed"] == 0  # the refused runs did not overwrite it
    shaped = []  # the resume's carry is a restore target shaped by tracing the init, never computed
    init = train.Programs.init
    with monkeypatch.context() as m, lowered() as names:
        m.setattr(train.Programs, "init", lambda self, key: shaped.append(isinstance(key, jax.core.Tracer))
                  or init(self, key))
        resumed = train.run(xsrl_config(killed, XSRL_SMALL + ["max_epochs=2", "resume=true"]))
    assert shaped == [True]
    # the in-process runs (uninterrupted, refused, resumed) built their programs once: the resume lowered no epoch
    assert "epoch" not in names, names
    assert resumed["epochs"] == 2
    a, b = run_leaves(str(full), 2), run_leaves(str(killed), 2)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    la = [m["train/loss_next_obs"] for m in read_metrics(str(full))]
    lb = [m["train/loss_next_obs"] for m in read_metrics(str(killed))]
    assert la == lb[:2]


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path):
    run_dir = tmp_path / "nan"
    cfg = xsrl_config(run_dir, XSRL_SMALL + ["max_epochs=1"])
    train.run(cfg)
    # poison the saved omega so that the next epoch's loss is NaN
    ck = Checkpointer(str(run_dir / "checkpoints"))
    xcfg = runs.algo_config(cfg["algo"], cfg["num_envs"])
    carry, meta = ck.restore(train.programs(cfg["env"], xcfg).init(jax.random.PRNGKey(0)))
    omega = jax.tree.map(lambda x: x * np.nan, carry.xsrl.omega)
    ck.save(1, carry.replace(xsrl=carry.xsrl.replace(omega=omega)), meta)
    with pytest.raises(train.TrainingError, match=r"NaN.*last good checkpoint \(epoch 1\)"):
        train.run(xsrl_config(run_dir, XSRL_SMALL + ["max_epochs=2", "resume=true"]))
    assert Checkpointer(str(run_dir / "checkpoints")).latest_step() == 1


def test_bad_configs_fail_before_compiling(tmp_path):
    p = _cli(["algo.w_lpbb=1"], tmp_path / "bad1", check=False, timeout=120)
    assert p.returncode != 0 and "w_lpbb" in p.stderr
    p = _cli(["env=hopper"], tmp_path / "bad2", check=False, timeout=120)
    assert p.returncode != 0 and "hopper" in p.stderr and "cheetah" in p.stderr and "pendulum" in p.stderr
    p = _cli(["algo=xsrl_full"], tmp_path / "bad3", check=False, timeout=120)
    assert p.returncode != 0 and "xsrl_maxent" in p.stderr
    with pytest.raises(ValueError, match=r"unknown algo option.*'w_lpbb'.*w_lpb"):
        runs.algo_config({"name": "xsrl", "w_lpbb": 1.0}, 32)
    with pytest.raises(ValueError, match=r"unknown env 'hopper'"):
        runs.make_env({"name": "hopper"}, 2)
    with pytest.raises(ValueError, match=r"unknown option.*'substep'"):
        runs.make_env({"name": "pendulum", "options": {"substep": 2}}, 2)
    with pytest.raises(FileNotFoundError, match="not an XSRL run directory"):
        evaluate.evaluate_run(str(tmp_path / "nowhere"))


def test_runs_of_one_config_share_their_programs():
    """A process keeps the programs of its last ``train.PROGRAMS_KEPT`` configs (the evicted ones are built again
    when asked for, at the cost of a compile: kept last in the file for speed only)."""
    env = {"name": "pendulum", "options": {}}
    a = runs.algo_config({"name": "xsrl", "state_dim": 20}, 2)
    progs = train.programs(env, a)
    same = runs.algo_config({"state_dim": 20, "name": "xsrl"}, 2)  # equal configs, other objects and key order
    assert train.programs({"options": {}, "name": "pendulum"}, same) is progs
    assert train.programs(env, runs.algo_config({"name": "xsrl", "state_dim": 21}, 2)) is not progs
    assert train.programs(env, runs.algo_config({"name": "xsrl", "state_dim": 20}, 4)) is not progs
    assert train.programs({"name": "pendulum", "options": {"n_stack": 2}}, a) is not progs
    # the learner's init (parameters, optimiser states) depends on the networks only: a config of other batch size
    # and schedules lowers to the same program (one compile through the persistent cache), another state_dim not
    key = jax.random.PRNGKey(0)
    hlo = lambda n, **algo: train.programs(env, runs.algo_config({"name": "xsrl", **algo}, n)).learner.lower(  # noqa
        key).as_text()
    assert hlo(4, state_dim=20, pi_batch_size=16, min_pi_update=128, epoch_steps=256) == hlo(2, state_dim=20) != \
        hlo(2, state_dim=21)
    recent = [train.programs(env, runs.algo_config({"name": "xsrl", "state_dim": 3 + n}, 2))
              for n in range(train.PROGRAMS_KEPT)]  # the oldest configs are dropped, the last ones kept
    assert train.programs(env, a) is not progs
    assert all(train.programs(env, runs.algo_config({"name": "xsrl", "state_dim": 3 + n}, 2)) is p
               for n, p in enumerate(recent[1:], start=1))
    with pytest.raises(ValueError, match="unknown env 'hopper'"):
        train.programs({"name": "hopper"}, a)
