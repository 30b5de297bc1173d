"""SAC populations (xsrl_jax.sac_population): member k of a population follows Brax's own ``train_sac`` (the solo
transfer run) of its seed, leaf by leaf; the population CLI writes run directories that the solo tools read; the
members' representation parameters are per-member data; bad member lists are refused (CPU, tiny budgets)."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import lowered_functions
from xsrl_jax.transfer import representations
from xsrl_jax.transfer import sac
from xsrl_jax.populations import sac as sp
from xsrl_jax.cli import sac_population as sp_cli
from xsrl_jax.errors import ConfigError
from xsrl_jax.transfer.representations import ReprEnv, ReprError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SEEDS = [5, 3]
HORIZON = 50
# 50-decision episodes, 16 envs, 16 evaluation episodes: 50 prefill actor steps (800 transitions), then epochs of 2
# actor steps of 8 gradient steps each. SHORT is one epoch (16 gradient steps); LEARN is 100 of the same epochs
# (1,600 gradient steps). Brax builds its programs from these shapes alone, so LEARN runs on SHORT's compiled
# programs (num_timesteps and num_evals only set the number of epochs).
SHAPE = dict(num_envs=16, grad_updates_per_step=8, batch_size=256, min_replay_size=800, max_replay_size=4000,
             num_eval_envs=16)
SHORT = dict(SHAPE, num_timesteps=800 + 32, num_evals=2)
LEARN = dict(SHAPE, num_timesteps=800 + 100 * 32, num_evals=101)
# final_episodes = num_eval_envs: the final score is Brax's last evaluation (no program of its own)
CLI_SHORT = ["preset=quick", f"env.options.task_horizon={HORIZON}", "final_episodes=16"] + [
    f"sac.{k}={v}" for k, v in SHORT.items()]
# Brax's train_sac runs its programs under pmap on one device, the population under jit(vmap) over members: XLA
# compiles the two to different programs (batched matrix products, other fusions), whose float32 sums round in
# another order (~1e-7 relative per operation). The initial parameters and the first evaluation agree; each SGD
# step lets the deviation grow, most in the biases (zero at init; Adam's early steps are ~lr x the sign of the
# gradient, so a near-zero gradient component flips with the rounding): after SHORT's 16 gradient steps the largest
# per-leaf relative distance (norm of the difference over the norm of the leaf) is 8e-3 (measured, a hidden
# bias of the policy), the kernels' 3e-4. Two seeds' runs are > 1 apart (checked below: not vacuous).
RTOL = 2e-2


def ground_truth_env() -> ReprEnv:
    env = representations.make_task_env("pendulum", pixels=False, task_horizon=HORIZON)
    return ReprEnv(env, representations.make_repr(env, {"name": "ground_truth"}))


def rel_dist(a, b) -> float:
    """Largest per-leaf distance relative to the leaf's size: ||a - b|| / ||b||."""
    d = jax.tree.map(lambda x, y: float(np.linalg.norm(np.asarray(x, np.float64) - np.asarray(y, np.float64)) /
                     (np.linalg.norm(np.asarray(y, np.float64)) + 1e-12)), a, b)
    return max(jax.tree.leaves(d))


@pytest.fixture(scope="module")
def runs():
    renv = ground_truth_env()
    scfg = sac.SACConfig(**SHORT)
    curve = []  # the solo run of member 1's seed (member 0's would cost another Brax run)
    with lowered_functions() as lowered:
        _, params, metrics = sac.train_sac(renv, scfg, SEEDS[1], lambda step, m: curve.append((int(step), m)))
    solo = {SEEDS[1]: {"params": params, "curve": curve, "metrics": metrics, "lowered": list(lowered)}}
    curve = []
    progs, state, metrics = sp.train(renv, scfg, SEEDS, progress_fn=lambda step, ms: curve.append((int(step), ms)))
    return {"renv": renv, "scfg": scfg, "solo": solo, "progs": progs, "state": state, "curve": curve,
            "metrics": metrics}


def test_members_follow_brax_train_sac(runs):
    scfg, state = runs["scfg"], runs["state"]
    params = (state.training.normalizer_params, state.training.policy_params)
    k, s = 1, SEEDS[1]  # member 1 against its seed's solo run: a wrong index or another member's data shows
    solo = runs["solo"][s]
    steps = SHORT["num_timesteps"]
    # the same evaluation points (env steps) as Brax's loop
    assert [st for st, _ in runs["curve"]] == [st for st, _ in solo["curve"]] == [0, steps]
    # Brax's two evaluations ran one program (xsrl_jax.transfer.brax_compat; without it the second traced and compiled again)
    assert solo["lowered"].count("generate_eval_unroll") == 1, solo["lowered"]
    mine = sp.member(params, k)
    dist = rel_dist(mine, solo["params"])
    assert dist < RTOL, (s, dist)
    # the normaliser saw exactly Brax's number of observations; the same gradient steps
    assert int(mine[0].count) == int(solo["params"][0].count) == steps
    assert int(sp.member(state.training.gradient_steps, k).to_numpy()) == sac.gradient_steps(scfg, steps) == 16
    assert int(sp.member(state.training.env_steps, k).to_numpy()) == steps
    # evaluation: the initial policy's episodes are the same ones, the final scores close
    for (_, ms), (_, ref) in zip(runs["curve"], solo["curve"]):
        np.testing.assert_allclose(ms[k]["eval/episode_score"], ref["eval/episode_score"], rtol=1e-4)
    for key in ("training/critic_loss", "training/actor_loss", "training/alpha", "training/buffer_current_size"):
        np.testing.assert_allclose(runs["metrics"][k][key], solo["metrics"][key], rtol=1e-3)
    # not vacuous: another seed's member is far outside the bound
    assert rel_dist(sp.member(params, 0)[1], runs["solo"][SEEDS[1]]["params"][1]) > 30 * RTOL


def test_sac_on_ground_truth_pendulum_improves(runs, tmp_path):
    """Brax SAC with the original's networks on the 5-d ground truth: LEARN, 100 epochs of the fixture's shapes
    (its compiled programs), 4,000 env steps."""
    scfg = sac.SACConfig(**LEARN)
    curve = []
    make_policy, params, _ = sac.train_sac(runs["renv"], scfg, 0, lambda s, m: curve.append((s, m)))
    assert len(curve) == 101 and curve[-1][0] == 4000
    before, after = curve[0][1]["eval/episode_score"], curve[-1][1]["eval/episode_score"]
    # 16 deterministic episodes of 50 decisions from the hanging start (theta = pi +- 0.3): a policy that does not
    # swing the pole up scores <= 4 * 50 * cos(pi - 0.3) = -191 (the untrained one: -198 measured); this one: -36
    assert before < -191 and after > -120, (before, after)
    assert sac.gradient_steps(scfg, curve[-1][0]) == (4000 - 800) // 16 * 8
    metrics = curve[-1][1]
    assert np.isclose(metrics["eval/episode_score"], metrics["eval/episode_reward"])  # the pendulum's score
    # the policy saved by a run is what RAE-explor loads
    run_dir = tmp_path / "gt"
    run_dir.mkdir()
    json.dump({"env": {"name": "pendulum"}, "repr": {"name": "ground_truth"}}, open(run_dir / "config.json", "w"))
    sac.save_policy(str(run_dir), params, {"obs_size": 5, "action_size": 1, "hidden": [128, 512, 128]})
    policy, _ = sac.load_policy(str(run_dir), deterministic=True, env_name="pendulum", repr_name="ground_truth")
    obs = jnp.ones((3, 5))
    mine = make_policy(params, deterministic=True)(obs, jax.random.PRNGKey(0))[0]
    np.testing.assert_allclose(policy(obs, jax.random.PRNGKey(0)), mine, rtol=1e-6)
    with pytest.raises(ReprError, match="uses repr 'ground_truth', not 'position'"):
        sac.load_policy(str(run_dir), env_name="pendulum", repr_name="position")


def test_population_cli_writes_solo_run_dirs(runs, tmp_path):
    """``python -m xsrl_jax.sac_population ... seeds=[5,3]``: one run directory per member, with what a solo
    transfer run writes (config, metrics, policy, result.json), read by load_policy and scripts/table4.py."""
    out = tmp_path / "pop"
    sp_cli.main(["env=pendulum", "repr=ground_truth", f"seeds=[{SEEDS[0]},{SEEDS[1]}]", *CLI_SHORT, f"run_dir={out}",
             "tensorboard=false", "progress=false"])
    spec = importlib.util.spec_from_file_location("table4", os.path.join(ROOT, "scripts", "table4.py"))
    table4 = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table4)
    found = table4.find_results([str(out)])
    assert [os.path.basename(r["dir"]) for r in found] == ["ground_truth_s3", "ground_truth_s5"]
    for k, s in enumerate(SEEDS):
        d = out / f"ground_truth_s{s}"
        assert {"config.json", "metrics.jsonl", "policy", "result.json"} <= set(os.listdir(d))
        res = json.load(open(d / "result.json"))
        assert res["seed"] == s and res["env"] == "pendulum" and res["label"] == "ground truth"
        assert res["population_size"] == 2 and res["population_index"] == k
        # the same program on the same data as the fixture's population: the same curve, to the last digit
        assert [r["eval/score"] for r in res["curve"]] == [float(ms[k]["eval/episode_score"])
                                                          for _, ms in runs["curve"]]
        assert res["final_score"] == res["curve"][-1]["eval/score"] and res["gradient_steps"] == 16
        assert json.load(open(d / "config.json"))["seed"] == s
        policy, meta = sac.load_policy(str(d), deterministic=True, env_name="pendulum", repr_name="ground_truth")
        obs = jnp.ones((3, 5))
        state = runs["state"]
        ref = runs["progs"].make_policy(sp.member((state.training.normalizer_params, state.training.policy_params),
                                                  k), deterministic=True)(obs, jax.random.PRNGKey(0))[0]
        np.testing.assert_array_equal(policy(obs, jax.random.PRNGKey(0)), ref)
    tab = table4.table(found, reps=50)
    assert tab["cells"]["pendulum/ground truth"]["n"] == 2
    # the solo transfer run of a member's config (Brax's train_sac) writes the same files and close numbers
    from xsrl_jax.transfer import run as transfer

    cfg, = sp_cli.configs(["env=pendulum", "repr=ground_truth", "seeds=[3]", *CLI_SHORT, f"run_dir={tmp_path}/solo",
                       "tensorboard=false", "progress=false"])
    solo = transfer.run(cfg)
    pop = json.load(open(out / "ground_truth_s3" / "result.json"))
    assert set(os.listdir(tmp_path / "solo" / "ground_truth_s3")) == set(os.listdir(out / "ground_truth_s3"))
    assert set(solo) | {"population_size", "population_index"} == set(pop)
    np.testing.assert_allclose(pop["final_score"], solo["final_score"], rtol=1e-4)
    assert [r["env_steps"] for r in pop["curve"]] == [r["env_steps"] for r in solo["curve"]]
    assert pop["gradient_steps"] == solo["gradient_steps"]
    # a finished population is not overwritten silently
    with pytest.raises(SystemExit) as e:
        sp_cli.main(["env=pendulum", "repr=ground_truth", "seeds=[5,3]", *CLI_SHORT, f"run_dir={out}"])
    assert e.value.code == 2


def test_representation_parameters_are_member_data(runs):
    """Members with their own representation parameters share one program: features W_k @ ground truth with
    W = I (the ground truth itself: member 0 is Brax's ground-truth run of its seed) and W = 2 I (member 1 sees
    features twice as large and learns its own policy)."""
    gt = runs["renv"]
    eye = jnp.eye(gt.repr.dim)
    empty = jnp.zeros((0,), jnp.float32)
    linear = representations.Representation(
        "linear", gt.repr.dim, False, eye,
        reset=lambda w, obs, key: (w @ gt.repr.reset({}, obs, key)[0], empty),
        step=lambda w, o, s, a, o1, key: (w @ gt.repr.step({}, o, s, a, o1, key)[0], empty))
    renv = ReprEnv(gt.env, linear)
    assert sp.program_key(renv) == sp.program_key(ReprEnv(gt.env, dataclasses.replace(linear, frozen=2 * eye)))
    assert sp.program_key(renv) != sp.program_key(gt)
    # the training programs alone (sp.train's init, prefill and epoch without its evaluations, which only draw
    # from the members' evaluation keys): the same training state as sp.train's
    progs, frozen = sp.make_programs(renv, runs["scfg"]), sp.stack([eye, 2 * eye])
    state = progs.prefill(progs.init(jnp.stack([sp.seed_key(3)] * 2), frozen), frozen)
    for _ in range(progs.steps.evals_after_init):
        state, _ = progs.epoch(state, frozen)
    norm, policy = state.training.normalizer_params, state.training.policy_params
    assert rel_dist(sp.member(policy, 0), runs["solo"][3]["params"][1]) < RTOL
    # member 1 trained on its own features: twice as large (its running std ~2x member 0's over the same env) and a
    # policy of its own (measured: 0.43 apart after 16 gradient steps, 50x member 0's distance to Brax's run; the
    # normaliser does not remove the factor exactly, so the two runs part from the first update on)
    np.testing.assert_allclose(norm.std[1] / norm.std[0], 2.0, rtol=0.2)
    assert rel_dist(sp.member(policy, 1), sp.member(policy, 0)) > 10 * RTOL


def test_bad_member_lists_are_refused(tmp_path):
    for args, msg in ((["seeds=[]"], "non-empty list"), (["seeds=3"], "non-empty list"),
                      (["seeds=[0,0]"], "repeats"), (["seeds=[0,x]"], "is not a seed"),
                      (["seed=1", "seeds=[0,1]"], "either seed= or seeds="),
                      (["repr=xsrl", "repr.run_dir=[a,a]", "seeds=[0]"], "repeats")):
        with pytest.raises(ConfigError, match=msg):
            sp_cli.configs(args)
    with pytest.raises(ConfigError, match="sac.num_envs"):
        sp_cli.configs(["seeds=[0,1]", "sac.num_envs=0"])
    cfgs = sp_cli.configs(["seeds=[0,1]", "repr=ground_truth", f"run_dir={tmp_path}"])
    assert [c["run_dir"] for c in cfgs] == [f"{tmp_path}/ground_truth_s0", f"{tmp_path}/ground_truth_s1"]
    assert [c["seed"] for c in cfgs] == [0, 1]
    # templates pair seed s with run s (a zip, not the product) and name each member's directory
    zipped = sp_cli.configs(["seeds=[0,1]", "repr=xsrl", f"repr.run_dir={tmp_path}/srl_s{{seed}}",
                         f"run_dir={tmp_path}/tr/xsrl_s{{seed}}"])
    assert [(c["seed"], c["repr"]["run_dir"], c["run_dir"]) for c in zipped] == [
        (s, f"{tmp_path}/srl_s{s}", f"{tmp_path}/tr/xsrl_s{s}") for s in (0, 1)]
    with pytest.raises(ConfigError, match="per-seed template: give seeds"):
        sp_cli.configs(["repr=xsrl", f"repr.run_dir={tmp_path}/srl_s{{seed}}"])
    with pytest.raises(ConfigError, match="distinct run_dir"):
        sp.run([cfgs[0], dict(cfgs[0])])


def test_members_take_the_members_formulation():
    """A pixel representation's convolutions in a population: ``repr.impl`` as networks.members_impl gives it (on
    CPU ``auto`` -> matmul); an explicit formulation and the state representations are kept."""
    from xsrl_jax import nets as networks

    for impl in ("auto", "lax", "fast", "matmul"):
        cfg = {"seed": 0, "repr": {"name": "xsrl", "run_dir": "r", "impl": impl}}
        out = sp.member_transfer_config(cfg)
        assert out["repr"] == {**cfg["repr"], "impl": networks.members_impl(impl)} and cfg["repr"]["impl"] == impl
    assert networks.members_impl("auto") == ("matmul" if jax.default_backend() == "cpu" else "auto")
    gt = {"seed": 0, "repr": {"name": "ground_truth"}}
    assert sp.member_transfer_config(gt) == gt
