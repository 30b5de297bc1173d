"""The maze's JAX twin (envs_mjx/maze.py): frames, kinematics, bump test, distractor, goal task, errors, XSRL."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx import maze as mz
from xsrl_jax.cli import evaluate
from xsrl_jax.algos import xsrl
from xsrl_jax.algos import xsrl_epoch

REFERENCE = Path(__file__).resolve().parent / "data" / "reference"
HEADINGS = {"east": 0.0, "north": math.pi / 2, "south": -math.pi / 2, "west": math.pi}


@pytest.fixture(scope="module")
def env():
    return envs_mjx.make("maze")


@pytest.mark.parametrize("name", sorted(HEADINGS))
def test_first_person_frames_match_the_original(env, name):
    import imageio.v3 as iio

    ref = iio.imread(REFERENCE / f"fpv_start_{name}.png")[::4, ::4, :3].astype(np.float64)  # 64x64 shown 4x
    img = np.asarray(jax.jit(env.render)(env.state_at(5.25, 3.75, HEADINGS[name]).pipeline_state))
    img = img.transpose(1, 2, 0).astype(np.float64)
    mse = np.mean((img - ref) ** 2)
    psnr = 10 * np.log10(255**2 / max(mse, 1e-12))
    assert psnr > 45, f"{name}: PSNR {psnr:.1f} dB against the original's frame"


def test_kinematics_heading_and_bumps(env):
    step = jax.jit(env.step_once)
    s = env.state_at(5.25, 3.75, 1.0)
    s = step(s, jnp.array([-1.0, 0.0]))  # west, free
    np.testing.assert_allclose(s.obs["ground_truth"][:2], [5.25 - mz.POS_MULTIPLIER, 3.75], atol=1e-6)
    assert float(s.obs["ground_truth"][2]) == pytest.approx(math.pi, abs=1e-6)
    s = step(s, jnp.array([0.0, 0.0]))  # no move: heading unchanged
    assert float(s.obs["ground_truth"][2]) == pytest.approx(math.pi, abs=1e-6)
    assert float(s.info["bumped"]) == 0
    s = step(s, jnp.array([0.5, 1.0]))  # north: y 3.75 + 0.253 = 4.003 < 4.05, free
    np.testing.assert_allclose(s.obs["ground_truth"][:2], [5.25 - 0.5 * mz.POS_MULTIPLIER, 3.75 + mz.POS_MULTIPLIER],
                               atol=1e-6)
    before = np.asarray(s.obs["ground_truth"][:2])
    assert bool(env.bump(s, jnp.array([0.0, 1.0])))  # y 4.256 > 4.05: would bump
    s = step(s, jnp.array([0.0, 1.0]))
    np.testing.assert_allclose(s.obs["ground_truth"][:2], before, atol=0)  # reverted ...
    assert float(s.obs["ground_truth"][2]) == pytest.approx(math.pi / 2, abs=1e-6)  # ... heading changed anyway
    assert float(s.info["bumped"]) == 1
    assert float(s.reward) == -1.0  # srl mode: -1 on a bump (spec 1.4), as the PyBullet twin


def test_state_at_builds_the_state_and_its_observation(env):
    s = jax.jit(env.state_at)(0.75, 2.0, -math.pi / 2)
    np.testing.assert_allclose(s.obs["ground_truth"], [0.75, 2.0, 1.5 * math.pi], atol=1e-6)
    assert int(s.info["steps"]) == 0 and int(s.info["horizon"]) == env.config.horizon and float(s.obs["time"][0]) == 0
    np.testing.assert_array_equal(s.obs["pixels"], jax.jit(env.render)(s.pipeline_state))
    np.testing.assert_array_equal(s.pipeline_state.wall_rgb, env.wall_rgb0)
    np.testing.assert_array_equal(s.info["last_obs"]["pixels"], s.obs["pixels"])
    # the state a reset draws, rebuilt from its pose, is that state
    r = jax.jit(env.reset)(jax.random.PRNGKey(5))
    x, y, th = (float(v) for v in r.obs["ground_truth"])
    np.testing.assert_array_equal(env.state_at(x, y, th).obs["pixels"], r.obs["pixels"])
    # the options: goal (task mode), distractor colour, horizon
    task = envs_mjx.make("maze", mode="task")
    t = task.state_at(3.0, 3.75, 0.0, goal=(1.0, 0.75), wall_rgb=(1.0, 0.0, 0.0), horizon=7)
    np.testing.assert_array_equal(t.obs["goal"], np.float32([1.0, 0.75]))
    np.testing.assert_array_equal(t.pipeline_state.wall_rgb, np.float32([1.0, 0.0, 0.0]))
    assert int(t.info["horizon"]) == 7


def test_bump_test_geometry():
    # spec 1.2: free region of the robot centre; the inner block starts at x 1.05 for 1.05 < y < 3.45
    free = [(0.46, 0.46), (5.54, 4.04), (1.0, 2.25), (1.04, 3.0), (3.0, 1.04), (3.0, 3.46), (5.25, 3.75)]
    wall = [(0.44, 2.0), (5.56, 0.75), (3.0, 0.44), (3.0, 4.06), (1.06, 2.25), (3.0, 1.06), (3.0, 3.44)]
    for x, y in free:
        assert not bool(mz.collides(np.float32(x), np.float32(y))), (x, y)
    for x, y in wall:
        assert bool(mz.collides(np.float32(x), np.float32(y))), (x, y)
    assert bool(mz.end_reached(5.24, 1.04)) and not bool(mz.end_reached(5.22, 1.04))
    assert not bool(mz.end_reached(5.3, 1.05))


def test_distractor_recolours_only_its_wall():
    env = envs_mjx.make("maze", distractor=True)
    s = env.state_at(5.25, 3.75, 0.0)  # facing the distractor wall (spec 1.6)
    s1 = jax.jit(env.step_once)(s, jnp.array([0.0, 0.0]))
    rgb = np.asarray(s1.pipeline_state.wall_rgb)
    assert not np.allclose(rgb, env.wall_rgb0) and np.all(rgb * 255 <= 254.5)
    full0, seg0 = jax.jit(env.render_full)(s.pipeline_state)
    full1, seg1 = jax.jit(env.render_full)(s1.pipeline_state)
    np.testing.assert_array_equal(seg0, seg1)
    changed = np.any(np.asarray(full0) != np.asarray(full1), -1)
    distractor = int(env.wall_geom_ids[-1])
    assert changed.any() and np.all(np.asarray(seg0)[changed] == distractor)
    # a reset keeps the colour (spec 1.6), and without the option the colour never changes
    r = jax.jit(lambda st: env.reset_done(st))(s1)
    np.testing.assert_array_equal(r.pipeline_state.wall_rgb, rgb)
    plain = envs_mjx.make("maze")
    s2 = jax.jit(plain.step_once)(plain.state_at(5.25, 3.75, 0.0), jnp.array([0.0, 0.0]))
    np.testing.assert_array_equal(s2.pipeline_state.wall_rgb, plain.wall_rgb0)


def test_task_mode_goal_reward_and_success():
    env = envs_mjx.make("maze", mode="task")
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 256))
    goal, pos = np.asarray(states.obs["goal"]), np.asarray(states.obs["ground_truth"][:, :2])
    in_zone = np.zeros(len(goal), bool)
    for (x0, x1), (y0, y1) in mz.ZONES:
        in_zone |= (goal[:, 0] >= x0) & (goal[:, 0] <= x1) & (goal[:, 1] >= y0) & (goal[:, 1] <= y1)
    assert in_zone.all()
    assert np.all(np.linalg.norm(goal - pos, axis=1) >= mz.START_GOAL_MIN_DIST - 1e-6)
    assert not np.any(mz.collides(pos[:, 0], pos[:, 1]))
    assert env.config.horizon == 100
    # one step towards the goal from 0.1 m away: reward 0 and success; far away: -1
    s = jax.tree.map(lambda x: x[0], states)
    g = s.pipeline_state.goal
    near = env.state_at(g[0] + 0.1, g[1], 0.0, goal=g)
    out = jax.jit(env.step_once)(near, jnp.array([-0.1, 0.0]))
    assert float(out.reward) == 0.0 and float(out.info["score"]) == 1.0
    out = jax.jit(env.step_once)(s, jnp.array([0.0, 0.0]))
    assert float(out.reward) == -1.0 and float(out.info["score"]) == 0.0


def test_bad_inputs():
    with pytest.raises(ValueError, match="inside a wall"):
        envs_mjx.make("maze", start_pos=(3.0, 2.25))
    with pytest.raises(ValueError, match="unknown option"):
        envs_mjx.make("maze", colour=1)
    with pytest.raises(ValueError, match="unknown option"):  # physics options mean nothing here
        envs_mjx.make("maze", substeps=2)
    with pytest.raises(ValueError, match="action_repeat and n_stack"):
        envs_mjx.make("maze", action_repeat=4)
    with pytest.raises(ValueError, match="unknown start"):
        envs_mjx.make("maze", start="middle")
    env = envs_mjx.make("maze")
    s = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        env.step(s, jnp.array([1.5, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(s, jnp.zeros(3))


def test_vecenv_resets_with_random_heading_and_staggered_horizons():
    venv = envs_mjx.make("maze", num_envs=3, srl_horizon=2, srl_stagger=2, check_actions=False)
    np.testing.assert_array_equal(venv.horizons, [2, 3, 4])
    st = jax.jit(venv.reset)(jax.random.PRNGKey(1))
    assert len(set(np.round(np.asarray(st.obs["ground_truth"][:, 2]), 4))) == 3  # random headings
    step = jax.jit(venv.step)
    a = jnp.array([[-0.5, 0.0]] * 3)
    st = step(st, a)
    st = step(st, a)  # agent 0 done at 2 decisions
    assert list(np.asarray(st.done)) == [1.0, 0.0, 0.0]
    np.testing.assert_allclose(st.info["last_obs"]["ground_truth"][0, :2], [5.25 - mz.POS_MULTIPLIER, 3.75],
                               atol=1e-6)
    np.testing.assert_allclose(st.obs["ground_truth"][0, :2], mz.FIXED_START, atol=0)
    assert int(st.info["steps"][0]) == 0 and int(st.info["steps"][1]) == 2


def test_xsrl_resamples_colliding_actions():
    venv = envs_mjx.make("maze", num_envs=4, check_actions=False, start_pos=(5.5, 4.0))  # in the corner
    cfg = xsrl.XSRLConfig(num_envs=4, pi_batch_size=4, min_pi_update=64, epoch_steps=64)
    spec = xsrl.Spec(n_stack=1, action_dim=2)
    carry = jax.jit(lambda k: xsrl_epoch.init_carry(venv, cfg, spec, k))(jax.random.PRNGKey(0))
    step = jax.jit(xsrl_epoch.make_step(venv, cfg, spec))
    bumped = 0
    for _ in range(8):
        carry, logs = step(carry)
        bumped += float(carry.env_state.info["bumped"].sum())
        assert int(logs["bump/unresolved"]) == 0
    assert bumped == 0  # spec 3.1: agents never bump during XSRL training
    # the rejection loop itself: only colliding agents are re-drawn, until none collides
    a0 = jnp.array([[1.0, 1.0], [-0.1, 0.0], [0.0, 1.0], [-1.0, -1.0]])
    bumps = lambda a: jax.vmap(venv.env.bump)(carry.env_state, a)  # noqa: E731
    draw = lambda k: (jax.random.uniform(k, (4, 2), minval=-1, maxval=1), jnp.zeros((4, 2)))  # noqa: E731
    a, _, rounds, left = jax.jit(lambda k: xsrl_epoch.resample_bumps(bumps, draw, a0, jnp.zeros((4, 2)), k, 500))(
        jax.random.PRNGKey(5))
    assert int(left) == 0 and int(rounds) >= 1 and not np.any(np.asarray(bumps(a)))
    ok = ~np.asarray(bumps(a0))
    np.testing.assert_array_equal(np.asarray(a)[ok], np.asarray(a0)[ok])


def test_expert_testset_goes_through_the_u_without_bumps():
    ts = evaluate.make_testset("maze")
    assert ts["observations"].shape == (481, 3, 64, 64) and ts["actions"].shape == (480, 2)
    xy = ts["measures"][:, :2]
    assert np.all(np.abs(ts["actions"]) <= 1)
    assert not np.any(mz.collides(xy[:, 0], xy[:, 1]))
    assert bool(mz.end_reached(xy[-1, 0], xy[-1, 1]))
    assert xy[:, 0].min() < 1.05 and xy[:, 1].min() < 1.05  # went through the connector


def test_training_records_the_end_of_maze_crossing(tmp_path):
    from xsrl_jax.training import train_xsrl as train

    cfg = {"seed": 0, "num_envs": 2, "run_dir": str(tmp_path / "run"), "resume": False, "max_steps": 0,
           "max_epochs": 1, "early_stopping": {"enabled": False, "window": 40, "patience": 40, "min_epochs": 80,
                                               "rel_tol": 1e-4},
           "eval_every": 0, "recon_every": 0, "video_every": 0, "video_steps": 10, "visit_every": 1,
           "stop_at_end": True, "tensorboard": False, "progress": False, "checkpoint_keep": 1,
           "testset_dir": os.environ["XSRL_TEST_TESTSETS"],
           "env": {"name": "maze", "options": {"start_pos": [5.2, 0.75]}},  # 0.03 m before the end line
           "algo": {"name": "xsrl_random", "pi_batch_size": 2, "min_pi_update": 16, "epoch_steps": 32}}
    summary = train.run(cfg)
    assert summary["stopped"] == "end_reached"
    det = json.loads((tmp_path / "run" / "end_detection.json").read_text())
    assert det == summary["end_detection"] and 1 <= det["gradients"] <= 32 and det["steps"] == 2 * det["gradients"]
    visits = np.load(tmp_path / "run" / "visits" / "visits_E000001.npy")
    assert visits.sum() == 2 * 32 and visits.shape == (45, 60)


def test_figure6_summary_and_plot(tmp_path):
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import figure6

    rows = [{"algo": a, "distractor": d, "seed": s, "reached": r, "steps": n, "budget": 5000}
            for a, d, s, r, n in [("xsrl", False, 0, True, 1000), ("xsrl", False, 1, True, 3000),
                                  ("xsrl_random", False, 0, False, 5000), ("xsrl_random", False, 1, True, 4000),
                                  ("xsrl", True, 0, True, 2000)]]
    groups = figure6.summarise(rows)
    g = {(x["algo"], x["distractor"]): x for x in groups}
    assert g[("xsrl", False)]["mean_steps"] == 2000 and g[("xsrl", False)]["reached"] == 2
    lo, hi = g[("xsrl", False)]["ci95"]
    assert 1000 <= lo <= 2000 <= hi <= 3000
    assert g[("xsrl_random", False)]["mean_is_lower_bound"] and not g[("xsrl", True)]["mean_is_lower_bound"]
    figure6.plot(rows, groups, str(tmp_path / "f6.png"))
    assert (tmp_path / "f6.png").stat().st_size > 1000
