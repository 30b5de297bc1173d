"""Populations (CPU): member k against the solo run of its seed, frozen and NaN members, the driver's run
directories, resume of every member."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np

from conftest import RAE_SMALL, XSRL_SMALL, rae_config, xsrl_config
from xsrl_jax.algos import rae
from xsrl_jax.training import train_rae
from xsrl_jax.cli import evaluate
from xsrl_jax.cli import train as train_cli
from xsrl_jax.populations import xsrl as population
from xsrl_jax.populations import rae as population_rae
from xsrl_jax.transfer import representations
from xsrl_jax.training import runner
from xsrl_jax.training import runs
from xsrl_jax.training import train_xsrl as train
from xsrl_jax.training.checkpoint import Checkpointer
from xsrl_jax.training.runlog import read_metrics

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TESTSETS = os.environ["XSRL_TEST_TESTSETS"]  # conftest.py
ENV = {"name": "pendulum", "options": {}}
_SMALL = xsrl_config("unused", XSRL_SMALL)  # conftest.py's small XSRL (4 agents, 16-step epochs, impl=matmul)
XCFG = runs.algo_config(_SMALL["algo"], _SMALL["num_envs"])
# vmap batches the members' matmuls, whose sums may run in another order: member k and the solo run of the same
# formulation may differ by float32 rounding, which the recurrent state, the Adam steps and the policies' actions
# (hence the physics) amplify over an epoch. Measured on a 2-core CPU after one 16-step epoch: the losses equal, the
# networks within 2e-7 (relative norm of a leaf's difference; float32's epsilon is 1.2e-7). The bounds leave a
# margin of ~50x for other CPUs and XLA versions; a wrong key, a missed update or another member's data differs by
# orders of magnitude more. Against the solo run of another formulation (impl=auto on CPU: XLA's convolution for
# some layers, xsrl_jax.nets.AUTO_CPU) the losses still agree to 1.1e-7 after that epoch but the networks only
# to 1.1e-3 (alpha's conv5 kernel): the decoder's gradient differs by ~1.7e-6 between formulations, and Adam's
# normalised first steps turn rounding-level gradients of either sign into full-size steps.
LOSS_RTOL, PARAM_RTOL = 1e-5, 1e-5


def _np(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def _assert_same(a, b):
    a, b = _np(a), _np(b)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def _assert_close(member, solo, member_losses, solo_losses):
    rel = np.abs(member_losses - solo_losses) / np.abs(solo_losses)
    print(f"loss relative difference: max {rel.max():.1e}")
    assert rel.max() < LOSS_RTOL
    worst = 0.0
    for net in ("phi", "omega", "iota", "pi"):
        for x, y in zip(_np(getattr(member.xsrl, net)), _np(getattr(solo.xsrl, net))):
            worst = max(worst, np.linalg.norm(x - y) / np.linalg.norm(y))
    print(f"networks: largest relative norm of a leaf's difference {worst:.1e}")
    assert worst < PARAM_RTOL


def test_member_k_is_the_solo_run_of_its_seed_and_frozen_members_stay():
    progs = train.programs(ENV, XCFG)
    group = population.group_programs(ENV, XCFG)
    seeds = [0, 1]
    pop = group.init(population.seed_keys(seeds))
    solo = [progs.init(jax.random.PRNGKey(s)) for s in seeds]
    for k in range(2):  # the same initial state as the solo run of the seed: bit for bit
        _assert_same(population.member(pop, k), solo[k])
    start = _np(pop)
    # one epoch with member 1 frozen: member 0 = one solo epoch; member 1 unchanged, bit for bit
    pop, logs, finite = group.epoch(pop, jnp.asarray([True, False]), {})
    assert finite.tolist() == [True, True] and np.asarray(logs["steps"]["loss_next_obs"]).shape == (2, 16)
    solo0, solo_logs = progs.epoch(solo[0])
    _assert_close(population.member(pop, 0), solo0, np.asarray(logs["steps"]["loss_next_obs"])[0],
                  np.asarray(solo_logs["steps"]["loss_next_obs"]))
    for x, y in zip(_np(population.member(pop, 1)), [a[1] for a in start]):
        np.testing.assert_array_equal(x, y)
    # a NaN in member 0's parameters: only member 0 reports it, and it keeps the state it had
    poisoned = pop.replace(xsrl=pop.xsrl.replace(omega=jax.tree.map(
        lambda x: x.at[0].multiply(jnp.nan), pop.xsrl.omega)))
    before = _np(poisoned)
    out, logs, finite = group.epoch(poisoned, jnp.asarray([True, True]), {})
    assert finite.tolist() == [False, True]
    for x, y in zip(_np(population.member(out, 0)), [a[0] for a in before]):
        np.testing.assert_array_equal(x, y)
    solo1, solo_logs = progs.epoch(solo[1])
    _assert_close(population.member(out, 1), solo1, np.asarray(logs["steps"]["loss_next_obs"])[1],
                  np.asarray(solo_logs["steps"]["loss_next_obs"]))


def _files(run_dir):
    out = set()
    for d, _, fs in os.walk(run_dir):
        out |= {os.path.relpath(os.path.join(d, f), run_dir) for f in fs}
    return {f for f in out if "tfevents" not in f and f"{os.sep}state{os.sep}" not in f}  # Orbax's own file names


def test_driver_writes_solo_run_dirs_resumes_every_member_and_stops_a_nan_member(tmp_path, monkeypatch):
    def cfgs(root, **over):
        extra = [f"{k}={v}" for k, v in over.items()]
        return [xsrl_config(root / f"s{s}", XSRL_SMALL + [f"seed={s}", *extra]) for s in (0, 1)]

    full = population.run(cfgs(tmp_path / "full", max_epochs=2))
    assert [s["epochs"] for s in full] == [2, 2] and all(s["stopped"] == "max_epochs" for s in full)
    # member 0's directory is the solo run's of seed 0: the same files, the same numbers (to float32 rounding)
    solo = train.run(xsrl_config(tmp_path / "solo", XSRL_SMALL + ["seed=0", "max_epochs=2"]))
    assert _files(tmp_path / "full" / "s0") == _files(tmp_path / "solo")
    assert json.load(open(tmp_path / "full" / "s0" / "config.json")) == {
        **json.load(open(tmp_path / "solo" / "config.json")), "run_dir": str(tmp_path / "full" / "s0")}
    print("epoch losses, member 0 / solo - 1:", np.asarray(full[0]["loss_history"]) / solo["loss_history"] - 1)
    np.testing.assert_allclose(full[0]["loss_history"], solo["loss_history"], rtol=LOSS_RTOL)
    np.testing.assert_allclose(full[0]["test_next_frame_error"], solo["test_next_frame_error"], rtol=LOSS_RTOL)
    assert not np.allclose(full[1]["loss_history"], solo["loss_history"], rtol=LOSS_RTOL)  # seed 1 is another run
    ck = lambda d: Checkpointer(str(d / "checkpoints"))  # noqa: E731
    tmpl = train.programs(ENV, XCFG).init(jax.random.PRNGKey(0))
    # (the evaluation CLI on a member's directory: test_train_cli_population_...)

    # stopped after one epoch, then resumed to two: every member as the uninterrupted population's
    part = tmp_path / "part"
    population.run(cfgs(part, max_epochs=1))
    resumed = population.run(cfgs(part, max_epochs=2, resume="true"))
    assert [s["epochs"] for s in resumed] == [2, 2]
    for s in ("s0", "s1"):
        _assert_same(ck(part / s).restore(tmpl, 2)[0], ck(tmp_path / "full" / s).restore(tmpl, 2)[0])
        la = [m["train/loss_next_obs"] for m in read_metrics(str(part / s))]
        assert la == [m["train/loss_next_obs"] for m in read_metrics(str(tmp_path / "full" / s))]

    # a wall-clock budget (max_time_s, its clock 1000 s ahead at every reading): both members stop after the same
    # first epoch, "max_time", with a summary (a finished run)
    ticks = iter(range(0, 10**6, 1000))
    monkeypatch.setattr(runner, "clock", lambda: float(next(ticks)))
    timed = population.run(cfgs(tmp_path / "timed", max_epochs=3, max_time_s=1500))
    monkeypatch.undo()
    assert [(s["stopped"], s["epochs"]) for s in timed] == [("max_time", 1), ("max_time", 1)]
    assert all(json.load(open(tmp_path / "timed" / s / "summary.json"))["stopped"] == "max_time" for s in ("s0", "s1"))

    # a NaN in member 0 (its saved omega poisoned): member 0 stops, its last good checkpoint kept; member 1 goes on
    c0 = ck(part / "s0")
    carry, meta = c0.restore(tmpl, 2)
    c0.save(2, carry.replace(xsrl=carry.xsrl.replace(omega=jax.tree.map(lambda x: x * np.nan, carry.xsrl.omega))),
            meta)
    out = population.run(cfgs(part, max_epochs=3, resume="true"))
    assert out[0]["stopped"] == "nan" and "last good checkpoint (epoch 2)" in out[0]["error"]
    assert out[1]["stopped"] == "max_epochs" and out[1]["epochs"] == 3
    assert ck(part / "s0").latest_step() == 2 and ck(part / "s1").latest_step() == 3
    assert json.load(open(part / "s1" / "summary.json"))["epochs"] == 3


def test_train_cli_population_writes_run_dirs_that_evaluate_and_transfer_read(tmp_path, monkeypatch, capsys):
    """The documented command (seeds= x algos=): a refusal as a user meets it (a subprocess); then the command through
    the training CLI's ``main`` in this process (its programs are this file's population programs, traced once per
    process), and the evaluation CLI's ``main`` on a member's directory."""
    root = tmp_path / "pop"
    args = ["env=pendulum", f"testset_dir={TESTSETS}", *XSRL_SMALL]
    bad = subprocess.run([sys.executable, "-m", "xsrl_jax.train", *args, "seeds=[0,x]", f"run_dir={root}"], cwd=ROOT,
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "'x' is not a seed" in bad.stderr and "Traceback" not in bad.stderr
    assert not root.exists()  # a refused command writes nothing
    monkeypatch.setattr(sys, "argv", ["xsrl_jax.train", *args, "seeds=[0,1]", "algos=[xsrl]", "max_epochs=1",
                                      f"run_dir={root}"])
    train_cli.main()  # no SystemExit: success
    out = capsys.readouterr().out
    printed = json.loads(out[out.rfind("\n[") + 1:])  # the summaries, printed last
    for seed, s in zip((0, 1), printed):
        d = root / f"xsrl_s{seed}"
        assert s["run_dir"] == str(d) and s["stopped"] == "max_epochs" and s["epochs"] == 1
        assert json.load(open(d / "config.json"))["seed"] == seed and json.load(open(d / "summary.json"))["epochs"] == 1
        assert "seeds=[0,1]" in open(d / "train.log").readline()
    evaluate.main([f"run_dir={root / 'xsrl_s1'}"])
    assert "probes on the" in capsys.readouterr().out
    ev = json.load(open(root / "xsrl_s1" / "eval.json"))
    assert ev["epoch"] == 1 and np.isclose(ev["test_next_frame_error"], printed[1]["test_next_frame_error"], rtol=1e-5)
    # the transfer CLI's representation of a member (its frozen phi from the member's checkpoint)
    env = representations.make_task_env("pendulum")
    rep = representations.make_repr(env, {"name": "xsrl", "run_dir": str(root / "xsrl_s0")})
    assert rep.dim == 20 and rep.meta["epoch"] == 1


def test_pretraining_populations_as_reproduce_starts_them_never_import_pytorch(tmp_path):
    """The XSRL and RAE populations as ``scripts/reproduce.py`` starts them (two CLI processes at once, TensorBoard
    on, a run_dir template), with the tests' stand-in torch first on their path (tests/conftest.py), which raises
    RuntimeError when imported: both finish, and every member's TensorBoard events hold its scalars and its
    reconstruction image. (On a GPU machine with PyTorch installed, tensorboardX's import of PyTorch killed these
    processes: ``Intel oneMKL FATAL ERROR: Cannot load libtorch_cpu.so``.) The programs are this file's (the same
    small configurations), loaded from the persistent compilation cache."""
    from test_logging import summaries

    template = str(tmp_path / "srl" / "{env}_{algo}_s{seed}")
    on = ["tensorboard=true", "max_epochs=1", f"testset_dir={TESTSETS}"]
    small = [o for o in XSRL_SMALL if o != "tensorboard=false"]
    rae_small = [o for o in RAE_SMALL if o != "tensorboard=false"]
    cmds = [[sys.executable, "-m", "xsrl_jax.train", "env=pendulum", "algos=[xsrl]", "seeds=[0,1]",
             f"run_dir={template}", "resume=false", *small, *on],
            [sys.executable, "-m", "xsrl_jax.rae", "env=pendulum", "seeds=[0,1]", f"run_dir={template}",
             "resume=false", *rae_small, *on]]
    procs = [subprocess.Popen(c, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for c in cmds]
    for c, p in zip(cmds, procs):
        out, err = p.communicate(timeout=1800)
        assert p.returncode == 0, f"{c}:\n{err[-3000:]}"
        assert "PyTorch" not in err
    for family in ("xsrl", "rae"):
        for seed in (0, 1):
            d = tmp_path / "srl" / f"pendulum_{family}_s{seed}"
            assert json.load(open(d / "summary.json"))["epochs"] == 1
            tags = {v.tag for _, v in summaries(str(d))}
            assert {"steps_per_s", "reconstruction"} <= tags, (d, sorted(tags))


# ------------------------------------------------------------------------------------------------------- RAE
def _worst_leaf(a, b):
    """The largest relative norm of a leaf's difference (leaves of norm 0 in ``b``: the absolute norm), and its
    path."""
    worst, where = 0.0, None
    for (path, x), y in zip(jax.tree_util.tree_flatten_with_path(a)[0], _np(b)):
        x, y = np.asarray(x, np.float64), y.astype(np.float64)
        d = np.linalg.norm(x - y) / max(np.linalg.norm(y), 1.0 if not np.any(y) else 0.0)
        if d > worst:
            worst, where = d, jax.tree_util.keystr(path)
    return worst, where


def test_rae_member_k_is_the_solo_rae_run_of_its_seed_and_writes_its_run_dir(tmp_path):
    seeds, epochs = (0, 1), 3
    cfgs = [rae_config(tmp_path / "pop" / f"s{s}", RAE_SMALL + [f"seed={s}", f"max_epochs={epochs}"]) for s in seeds]
    rcfg = rae.rae_config(cfgs[0]["rae"], 2)
    g = population_rae.group_programs(cfgs[0]["env"], rcfg)
    pop = g.init(population.seed_keys(seeds))
    solo = [g.progs.init(jax.random.PRNGKey(s)) for s in seeds]
    for k in range(2):  # the solo run's initial state of the seed, bit for bit
        _assert_same(population.member(pop, k), solo[k])
    # one epoch of both members: member k = the solo epoch of its seed, every leaf of the carry (networks, Adam
    # states, env states, keys) within LOSS_RTOL / PARAM_RTOL (the reason above: batched matmuls sum in another
    # order); the actions are random (from the keys), so the env states are the solo run's exactly and only the
    # networks' rounding differs, never amplified through the actions as in XSRL. Measured on a 2-core CPU after one
    # 8-step epoch: losses within 1.2e-7, the worst leaf 2.0e-6 (Adam's second moment of an encoder kernel: a square
    # of the gradients, so twice their relative rounding, on entries near 0)
    pop, logs, finite = g.epoch(pop, jnp.asarray([True, True]), {})
    assert finite.tolist() == [True, True] and np.asarray(logs["loss"]).shape == (2, 8)
    for k in range(2):
        solo_k, solo_logs = g.progs.epoch(solo[k])
        rel = np.abs(np.asarray(logs["loss"])[k] / np.asarray(solo_logs["loss"]) - 1)
        worst, where = _worst_leaf(population.member(pop, k), solo_k)
        print(f"member {k}: loss relative difference max {rel.max():.1e}, carry leaves {worst:.1e} ({where})")
        assert rel.max() < LOSS_RTOL and worst < PARAM_RTOL
        _assert_same(population.member(pop, k).env_state, solo_k.env_state)

    # the driver: each member's run directory is the solo RAE run's of its seed (files, config, numbers); over
    # 3 epochs (24 Adam steps) the test-set reconstruction error stays within the same bound
    out = population_rae.run(cfgs)
    assert [s["epochs"] for s in out] == [epochs, epochs] and all(s["stopped"] == "max_epochs" for s in out)
    ref = train_rae.run(rae_config(tmp_path / "solo", RAE_SMALL + ["seed=0", f"max_epochs={epochs}"]))
    assert _files(tmp_path / "pop" / "s0") == _files(tmp_path / "solo")
    assert json.load(open(tmp_path / "pop" / "s0" / "config.json")) == {
        **json.load(open(tmp_path / "solo" / "config.json")), "run_dir": str(tmp_path / "pop" / "s0")}
    assert {k for k in out[0]} == {k for k in ref} and out[0]["explor"] is False
    print("epoch losses, member 0 / solo - 1:", np.asarray(out[0]["loss_history"]) / ref["loss_history"] - 1)
    print("test error, member 0 / solo - 1:",
          out[0]["test_reconstruction_error"] / ref["test_reconstruction_error"] - 1)
    np.testing.assert_allclose(out[0]["loss_history"], ref["loss_history"], rtol=LOSS_RTOL)
    np.testing.assert_allclose(out[0]["test_reconstruction_error"], ref["test_reconstruction_error"], rtol=LOSS_RTOL)
    assert not np.allclose(out[1]["loss_history"], ref["loss_history"], rtol=LOSS_RTOL)  # seed 1 is another run
    # the transfer CLI's representation of a member: its encoder from the member's last checkpoint
    loaded = train_rae.load_encoder(str(tmp_path / "pop" / "s1"), representations.make_task_env("pendulum"))
    assert loaded["epoch"] == epochs and loaded["explor"] is False
