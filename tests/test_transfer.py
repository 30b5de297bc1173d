"""Transfer (SAC on frozen representations, spec 6, 7): the Brax shim, the wrapper's recurrence (spec 6.3), the
representations' shapes, refused run directories, and the end-to-end pipeline XSRL run -> transfer CLI ->
scripts/table4.py (CPU, tiny budgets). That SAC learns: tests/test_sac_population.py."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx.pendulum import Pendulum
from xsrl_jax.transfer import brax_compat
from xsrl_jax.transfer import representations
from xsrl_jax.transfer import sac
from xsrl_jax.transfer import run as transfer
from xsrl_jax.algos import xsrl
from xsrl_jax.transfer.representations import ReprEnv, ReprError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(module_args, timeout=900):
    cmd = [sys.executable, *module_args]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise AssertionError(f"{cmd} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return p


@pytest.fixture(scope="module")
def xsrl_run(small_run):
    """A small XSRL run on the pendulum (conftest.py's, by the training CLI: 3 epochs)."""
    return small_run.path


def test_brax_compat_shim():
    tree = {"a": jnp.arange(3.0), "b": (jnp.int32(4), np.ones((2, 2), np.float32))}
    out = brax_compat.device_put_replicated(tree, jax.local_devices()[:1])
    assert out["a"].shape == (1, 3) and out["b"][0].shape == (1,) and out["b"][1].shape == (1, 2, 2)
    np.testing.assert_array_equal(out["a"][0], tree["a"])
    assert int(out["b"][0][0]) == 4
    brax_compat.install()
    assert hasattr(jax, "device_put_replicated") and not brax_compat.needed()
    assert brax_compat.install() is False  # idempotent
    from brax.training import acting  # its Evaluator starts on the later evaluations' mesh (test_sac_population.py)

    assert acting.Evaluator.__init__.xsrl_jax_shim and acting.Evaluator.__init__.__wrapped__.__name__ == "__init__"


def test_score_normalisation_constants():
    assert transfer.normalise_score("pendulum", -312.0) == 0.0 and transfer.normalise_score("pendulum", 894.0) == 1.0
    assert np.isclose(transfer.normalise_score("cheetah", 2646.0), 1.0)
    assert transfer.normalise_score("maze", 0.25) == 0.25
    with pytest.raises(ValueError, match="hopper"):
        transfer.normalise_score("hopper", 1.0)


def test_xsrl_wrapper_carries_the_state_as_spec_6_3(xsrl_run):
    """A scripted episode through the horizon: s_0 = phi(o_0, eps, 0); s_{t+1} = phi(o_t, s_t, a_t) with the
    previous observation; at the automatic reset s <- phi(o_0', eps', 0); the observation is s itself."""
    env = representations.make_task_env("pendulum", task_horizon=3)
    rep = representations.make_repr(env, {"name": "xsrl", "run_dir": xsrl_run})
    renv = ReprEnv(env, rep)
    loaded = representations.load_xsrl(xsrl_run, env)
    nets, xcfg, phi = loaded.nets, loaded.xcfg, loaded.carry.xsrl.phi
    assert renv.observation_size == 20 and rep.meta["algo"] == "xsrl"
    assert rep.meta["epoch"] == json.load(open(os.path.join(xsrl_run, "summary.json")))["epochs"] == 3
    o = lambda pix: xsrl.pixels_to_input(jnp.asarray(pix)[None])  # noqa: E731

    key = jax.random.PRNGKey(3)
    state = jax.jit(renv.reset)(key)
    _, k_repr, _ = jax.random.split(key, 3)
    s0 = xsrl.reset_state(nets, xcfg, phi, o(state.pipeline_state["env"].obs["pixels"]), k_repr, 1)[0]
    np.testing.assert_allclose(state.obs, s0, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(state.obs, state.info["repr_s"])

    step = jax.jit(renv.step)
    actions = [0.7, -0.3, 1.0, -1.0]  # the 3rd step ends the episode (horizon 3)
    for t, a in enumerate(actions):
        prev_pix = state.pipeline_state["env"].obs["pixels"]
        s_prev = state.info["repr_s"]
        _, _, k_reset = jax.random.split(state.info["rng"], 3)
        action = jnp.array([a], jnp.float32)
        state = step(state, action)
        new_pix = state.pipeline_state["env"].obs["pixels"]
        if t == 2:  # reset: the new episode's first observation, noise from the step's key
            assert float(state.done) == 1.0 and float(state.info["truncation"]) == 1.0
            assert int(state.info["steps"]) == 3 and int(state.pipeline_state["env"].info["steps"]) == 0
            want = xsrl.reset_state(nets, xcfg, phi, o(new_pix), k_reset, 1)[0]
        else:  # one observation behind: phi of the observation the action was taken on
            assert float(state.done) == 0.0
            want = xsrl.phi_apply(nets, phi, o(prev_pix), s_prev[None], action[None])[0]
            not_want = xsrl.phi_apply(nets, phi, o(new_pix), s_prev[None], action[None])[0]
            assert not np.allclose(state.obs, not_want, atol=1e-4)
        np.testing.assert_allclose(state.obs, want, rtol=1e-4, atol=1e-5)
        np.testing.assert_array_equal(state.obs, state.info["repr_s"])
    # the score increments sum to the env's score of the finished episode (the return for the pendulum)
    assert np.isfinite(float(state.metrics["score"]))
    # repr.impl: phi's convolutions in any formulation, whatever the run trained with (the same parameters, the
    # same features to float32 rounding); the formulation is recorded
    obs = state.pipeline_state["env"].obs
    s_zero, action = jnp.zeros_like(state.info["repr_s"]), jnp.array([0.5], jnp.float32)
    feats = {}
    for impl in ("matmul", "lax"):
        r = representations.make_repr(env, {"name": "xsrl", "run_dir": xsrl_run, "impl": impl})
        assert r.meta["impl"] == impl
        feats[impl] = jax.jit(r.step)(r.frozen, obs, s_zero, action, obs, key)[0]
    np.testing.assert_allclose(feats["matmul"], feats["lax"], rtol=1e-4, atol=1e-5)
    assert np.abs(feats["lax"]).max() > 1.0  # phi's output, not the zero state passed through


class _GoalPendulum(Pendulum):
    """A pendulum whose observation has a goal, as the maze's (the goal is appended to every representation)."""

    def state_obs(self, data):
        out = super().state_obs(data)
        out["goal"] = jnp.array([0.25, -0.5], jnp.float32)
        return out


def test_every_representation_has_its_shape(xsrl_run):
    key = jax.random.PRNGKey(0)
    shapes = {}
    envs = {False: representations.make_task_env("pendulum", pixels=False),
            True: representations.make_task_env("pendulum")}
    sizes = envs[True].observation_size
    obs = {k: jax.ShapeDtypeStruct(v, jnp.uint8 if k == "pixels" else jnp.float32) for k, v in sizes.items()}
    a = jax.ShapeDtypeStruct((1,), jnp.float32)
    for cfg, pixels in [({"name": "ground_truth"}, False), ({"name": "position"}, False),
                        ({"name": "open_loop"}, False), ({"name": "random_network"}, True),
                        ({"name": "xsrl", "run_dir": xsrl_run}, True)]:
        rep = representations.make_repr(envs[pixels], cfg, key)
        assert rep.pixels == pixels
        feat, s = jax.eval_shape(rep.reset, rep.frozen, obs, key)
        feat2, s2 = jax.eval_shape(rep.step, rep.frozen, obs, s, a, obs, key)
        assert feat.shape == feat2.shape == (rep.dim,) and feat.dtype == jnp.float32 and s.shape == s2.shape
        shapes[cfg["name"]] = (rep.dim, s.shape[0])
    # (dim, recurrent state): only XSRL carries a state
    assert shapes == {"ground_truth": (5, 0), "position": (3, 0), "open_loop": (1, 0), "random_network": (20, 0),
                      "xsrl": (20, 20)}
    # the whole wrapper on a batch of 3 agents: reset, then one step (traced, not compiled)
    renv = ReprEnv(envs[True], rep)
    first, after = jax.eval_shape(lambda k: (lambda st: (st, renv.step(st, jnp.zeros((3, 1)))))(renv.reset(k)),
                                  jax.random.split(key, 3))
    assert first.obs.shape == after.obs.shape == (3, 20) and after.obs.dtype == jnp.float32
    assert after.info["truncation"].shape == after.reward.shape == after.metrics["score"].shape == (3,)
    assert after.info["repr_s"].shape == (3, 20)
    # the paper's N(0, 0.02) init: kernels of std 0.02, zero biases; any state_dim
    env = envs[True]
    rep = representations.random_network_repr(env, 30, "normal", key)
    assert rep.dim == 30 and rep.pixels
    kern = np.concatenate([np.ravel(x) for p, x in jax.tree_util.tree_flatten_with_path(rep.frozen)[0]
                           if "kernel" in jax.tree_util.keystr(p)])
    assert abs(kern.std() - 0.02) < 1e-3
    # the state baselines read the env's vectors; a goal is appended whenever the env's observation has one
    genv = _GoalPendulum(envs_mjx.default_config("pendulum", "task"))
    renv = ReprEnv(genv, representations.make_repr(genv, {"name": "ground_truth"}))
    assert renv.has_goal and renv.observation_size == 7
    assert jax.eval_shape(renv.reset, key).obs.shape == (7,)
    obs = {"ground_truth": jnp.arange(10.0).reshape(2, 5), "goal": jnp.array([[0.25, -0.5], [1.0, 2.0]])}
    np.testing.assert_array_equal(renv._features(obs["ground_truth"], obs),
                                  [[0, 1, 2, 3, 4, 0.25, -0.5], [5, 6, 7, 8, 9, 1.0, 2.0]])
    # the maze: its goal follows the state, and the SAC discount is 0.99 (no action repeat)
    maze = representations.make_task_env("maze", pixels=False)
    renv = ReprEnv(maze, representations.make_repr(maze, {"name": "ground_truth"}))
    assert renv.has_goal and renv.observation_size == 5 and renv.horizon == 100
    st = jax.eval_shape(lambda k: renv.step(renv.reset(k), jnp.zeros((2, 2))), jax.random.split(key, 2))
    assert st.obs.shape == (2, 5) and sac.SACConfig().discount(maze.config.action_repeat) == 0.99
    # pendulum-only 'position' is refused where the env has none
    with pytest.raises(ReprError, match="position"):
        representations.make_repr(representations.make_task_env("cheetah", pixels=False), {"name": "position"})
    with pytest.raises(ReprError, match="valid"):
        representations.make_repr(env, {"name": "pixels"})


def test_refuses_missing_or_mismatched_run_directories(xsrl_run, tmp_path):
    env = representations.make_task_env("pendulum")
    with pytest.raises(ReprError, match="does not exist"):
        representations.make_repr(env, {"name": "xsrl", "run_dir": str(tmp_path / "nowhere")})
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReprError, match="not a XSRL run directory"):
        representations.make_repr(env, {"name": "xsrl", "run_dir": str(tmp_path / "empty")})
    with pytest.raises(ReprError, match="needs repr.run_dir"):
        representations.make_repr(env, {"name": "xsrl", "run_dir": None})
    # wrong env
    with pytest.raises(ReprError, match="trained on env 'pendulum', not on 'cheetah'"):
        representations.make_repr(representations.make_task_env("cheetah"), {"name": "xsrl", "run_dir": xsrl_run})
    # wrong state dimension: asked for another one, or a config.json that does not match its checkpoint
    with pytest.raises(ReprError, match="state dimension 20, not the requested repr.state_dim=30"):
        representations.make_repr(env, {"name": "xsrl", "run_dir": xsrl_run, "state_dim": 30})
    bad = tmp_path / "edited"
    shutil.copytree(xsrl_run, bad)
    cfg = json.load(open(bad / "config.json"))
    cfg["algo"]["state_dim"] = 30
    json.dump(cfg, open(bad / "config.json", "w"))
    with pytest.raises(ReprError, match=r"does not match its config.json.*incompatible leaf"):
        representations.make_repr(env, {"name": "xsrl", "run_dir": str(bad)})
    shutil.rmtree(bad / "checkpoints")
    with pytest.raises(ReprError, match="has no checkpoint"):
        representations.make_repr(env, {"name": "xsrl", "run_dir": str(bad)})
    with pytest.raises(ReprError, match="not an RAE run directory"):
        representations.make_repr(env, {"name": "rae", "run_dir": xsrl_run})
    with pytest.raises(ReprError, match=r"repr.impl='cudnn'.*valid: \['auto', 'lax', 'fast', 'matmul'\]"):
        representations.make_repr(env, {"name": "xsrl", "run_dir": xsrl_run, "impl": "cudnn"})
    with pytest.raises(ReprError, match=r"unknown option.*'run_dirr'"):
        representations.make_repr(env, {"name": "xsrl", "run_dirr": xsrl_run})
    with pytest.raises(ValueError, match=r"unknown sac option.*'lr'"):
        sac.sac_config({"lr": 1e-3})


@pytest.mark.slow
def test_end_to_end_xsrl_transfer_table4(xsrl_run, tmp_path):
    """From an XSRL run: the transfer CLI (quick preset) writes curves and result.json, table4.py the report."""
    runs = tmp_path / "transfer"
    out = _run(["-m", "xsrl_jax.transfer", "env=pendulum", "repr=xsrl", f"repr.run_dir={xsrl_run}", "seed=0",
                "preset=quick", "sac.num_evals=1", f"run_dir={runs}/pendulum_xsrl_s0", "tensorboard=false"])
    assert "final_score" in out.stdout
    res = json.load(open(runs / "pendulum_xsrl_s0" / "result.json"))
    assert res["env"] == "pendulum" and res["repr"] == "xsrl" and res["label"] == "XSRL" and res["obs_size"] == 20
    assert res["repr_meta"]["run_dir"] == os.path.abspath(xsrl_run) and res["final_episodes"] == 4
    # the final score is the mean of the final policy's episodes (Brax's last evaluation when it is those episodes);
    # that SAC learns: test_sac_population.py's test_sac_on_ground_truth_pendulum_improves (these budgets: a smoke's)
    scores = res["final_scores"]
    want = np.mean(scores) if scores is not None else res["curve"][-1]["eval/score"]
    assert scores is None or len(scores) == res["final_episodes"]
    assert np.isfinite(res["final_score"]) and np.isclose(res["final_score"], want)
    assert np.isclose(res["final_score_normalised"], (res["final_score"] + 312.0) / (894.0 + 312.0))
    assert res["curve"] and res["curve"][-1]["env_steps"] >= 320
    from xsrl_jax.training.runlog import read_metrics

    assert any("eval/score" in m for m in read_metrics(str(runs / "pendulum_xsrl_s0")))
    assert os.path.isdir(runs / "pendulum_xsrl_s0" / "policy")
    # a finished run directory is not overwritten silently
    p = subprocess.run([sys.executable, "-m", "xsrl_jax.transfer", "repr=ground_truth", "preset=quick",
                        f"run_dir={runs}/pendulum_xsrl_s0"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode != 0 and "overwrite=true" in p.stderr
    # the report
    report_dir = tmp_path / "table4"
    srl = tmp_path / "srl"  # an SRL runs' directory holding a copy of the run (found by --srl, the original by the
    shutil.copytree(xsrl_run, srl / "pendulum_xsrl_s0")  # transfer result's repr_meta)
    p = _run([os.path.join("scripts", "table4.py"), "--runs", str(runs), "--srl", str(srl),
              "--out", str(report_dir), "--reps", "200"])
    assert "| XSRL |" in p.stdout and "Figure 4" in p.stdout
    for f in ("table4.md", "table4.json", "fig7_learning_curves.png", "fig4_prediction_error.png"):
        assert os.path.getsize(report_dir / f) > 0, f
    rep = json.load(open(report_dir / "table4.json"))
    cell = rep["table"]["cells"]["pendulum/XSRL"]
    assert cell["n"] == 1 and np.isclose(cell["mean"], res["final_score_normalised"])
    assert np.isclose(cell["iqm"], cell["mean"]) and cell["iqm_ci"][0] <= cell["iqm"] <= cell["iqm_ci"][1]
    # each cell states its seeds and budgets, and the paper's value beside ours (marked when our CI excludes it)
    steps = json.load(open(os.path.join(xsrl_run, "summary.json")))["steps"]
    assert cell["seeds"] == [0] and cell["pretraining_steps"] == f"{steps:,}" and cell["paper"] == [1.0, 0.0]
    assert cell["sac_env_steps"] == f"{res['env_steps']:,}" and cell["excludes_paper"] == (cell["iqm_ci"][1] < 1.0)
    assert "| XSRL | " in p.stdout and "| 1 ± 0 |" in p.stdout
    assert sorted(r["dir"] for r in rep["srl"]) == sorted([str(srl / "pendulum_xsrl_s0"), os.path.abspath(xsrl_run)])
    assert all(r["label"] == "XSRL" and np.isfinite(r["final"]) for r in rep["srl"])
    assert rep["srl"][0]["final"] == rep["srl"][1]["final"]  # the same run twice
