"""The MJX torque envs' physics API: physics steps per decision, ``state_at``, ``step_trace``, reward terms; the
cheetah against its PyBullet twin (``envs_bullet``: pybullet is a test dependency)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from conftest import UNCHECKED
from envs_mjx.base import PHYSICS_DT

TRACED = [(4, 3), (1, 1), (5, 3)]  # the default, a single step, and more steps than frames
PAIRS = [(3, 3), (4, 1), (6, 2)]  # and these: as many frames as steps, one frame, two: six pairs counted in all


@pytest.mark.parametrize("action_repeat,n_stack", PAIRS)
def test_physics_steps_per_decision(action_repeat, n_stack):
    """One decision of the env's step is exactly ``action_repeat`` physics steps, whatever ``n_stack`` (MJX's clock
    counts them)."""
    env = envs_mjx.make("pendulum", action_repeat=action_repeat, n_stack=n_stack, pixels=False, **UNCHECKED)
    state = env.state_at(jnp.array([0.1, 2.5]), jnp.array([0.3, -1.0]))
    out = jax.jit(env.step)(state, jnp.array([0.6]))
    assert float(out.pipeline_state.time) == pytest.approx(action_repeat * PHYSICS_DT, rel=1e-5)
    assert int(out.info["steps"]) == 1 and out.obs["pixels"].shape == (3 * n_stack, 64, 64)


@pytest.mark.parametrize("action_repeat,n_stack", TRACED)
def test_step_trace_is_the_decision_step_by_step(action_repeat, n_stack):
    """The trace has one state per physics step and ends at the decision's state, which ``physics_step``
    reproduces step by step; the plain step is the same decision."""
    env = envs_mjx.make("pendulum", action_repeat=action_repeat, n_stack=n_stack, pixels=False, **UNCHECKED)
    state = env.state_at(jnp.array([0.1, 2.5]), jnp.array([0.3, -1.0]))
    action = jnp.array([0.6])
    out, trace = jax.jit(env.step_trace)(state, action)
    assert float(out.pipeline_state.time) == pytest.approx(action_repeat * PHYSICS_DT, rel=1e-5)
    assert trace["qpos"].shape == (action_repeat, 2) and trace["qvel"].shape == (action_repeat, 2)
    assert trace["reward_terms"]["upright"].shape == (action_repeat,)
    np.testing.assert_array_equal(trace["qpos"][-1], out.pipeline_state.qpos)
    # committed, as the step's outputs are (state_at ran op by op): the next calls reuse the first call's program
    data = jax.device_put(state.pipeline_state, jax.devices()[0])
    step = jax.jit(env.physics_step)
    for k in range(action_repeat):
        data, terms, _ = step(data, action)
        np.testing.assert_allclose(data.qpos, trace["qpos"][k], atol=1e-6)
    np.testing.assert_allclose(float(out.reward), action_repeat * float(terms["upright"]), rtol=1e-6)
    same = jax.jit(env.step)(state, action)  # the plain step: the same decision, action_repeat physics steps
    np.testing.assert_array_equal(same.pipeline_state.qpos, out.pipeline_state.qpos)
    assert float(same.pipeline_state.time) == pytest.approx(action_repeat * PHYSICS_DT, rel=1e-5)
    assert int(same.info["steps"]) == 1 and same.obs["pixels"].shape == (3 * n_stack, 64, 64)


def test_state_at_builds_the_observation():
    env = envs_mjx.make("pendulum")
    qpos, qvel = jnp.array([0.2, 0.5]), jnp.array([-0.4, 1.5])
    state = jax.jit(env.state_at)(qpos, qvel)
    np.testing.assert_allclose(state.obs["ground_truth"], [0.2, -0.4, np.cos(0.5), np.sin(0.5), 1.5], atol=1e-6)
    reset = jax.jit(env.reset)(jax.random.PRNGKey(0))
    assert jax.tree.structure(state) == jax.tree.structure(reset)
    frames = np.asarray(state.obs["pixels"]).reshape(3, 3, 64, 64)
    assert np.array_equal(frames[0], frames[2]) and not np.array_equal(frames[0], np.asarray(reset.obs["pixels"][:3]))
    with pytest.raises((ValueError, TypeError)):
        env.state_at(jnp.zeros(3), jnp.zeros(2))


@pytest.fixture(scope="module")
def cheetah():
    """The shipped cheetah without frames, its jitted reset and step_trace (one program each for this file's tests)."""
    env = envs_mjx.make("cheetah", pixels=False, **UNCHECKED)
    return env, jax.jit(env.reset), jax.jit(env.step_trace)


def test_cheetah_reward_terms_and_contacts(cheetah):
    """The cheetah's info holds the last physics step's alive / progress / electricity (reward = 4 x their sum) and
    the feet contacts; the original's progress is one physics step late: 0 on the first step after a reset."""
    env, reset, step_trace = cheetah
    state = reset(jax.random.PRNGKey(0))
    assert set(state.info["reward_terms"]) == {"alive", "progress", "electricity"}
    action = jnp.full(6, 0.5, jnp.float32)  # not jnp.full's weak type: the next test's signature, one program
    out, trace = step_trace(state, action)
    terms = out.info["reward_terms"]
    assert float(out.reward) == pytest.approx(4 * sum(float(v) for v in terms.values()), rel=1e-6)
    assert float(terms["electricity"]) == pytest.approx(-0.1 * 0.25)
    prog = np.asarray(trace["reward_terms"]["progress"])
    assert prog[0] == 0.0 and np.all(prog[1:] != 0)
    assert float(out.info["score"]) == pytest.approx(prog.sum(), rel=1e-6)
    fresh = envs_mjx.make("cheetah", pixels=False, late_progress=False, **UNCHECKED)
    _, tr = jax.jit(fresh.step_trace)(jax.jit(fresh.reset)(jax.random.PRNGKey(0)), action)
    np.testing.assert_allclose(prog[1:], np.asarray(tr["reward_terms"]["progress"])[:-1], rtol=0, atol=1e-6)
    assert out.info["feet_contact"].shape == (2,)
    assert float(np.asarray(out.info["feet_contact"]).sum()) == 0  # still in the air after one decision
    # before any contact the shipped cheetah (PyBullet's link damping) follows the original's (the PyBullet twin) to
    # 1e-6 in qpos (measured 6.5e-7; MuJoCo without the damping 5e-3) and in the ground truth it reads (the torso's
    # pose and velocity as the original reads them, one sub-step stale)
    from envs_bullet.torque import TorqueBulletEnv

    bullet = TorqueBulletEnv("cheetah", render=False)
    bullet.reset()
    obs, reward, _, _ = bullet.step(np.asarray(action))
    qpos, _ = bullet.get_state()
    bullet.close()
    np.testing.assert_allclose(np.asarray(out.pipeline_state.qpos, np.float64), qpos, rtol=0, atol=1e-6)
    assert abs(float(out.reward) - reward) < 5e-5  # measured 7.7e-6 (without the damping 6.6e-4)
    gt = np.asarray(out.obs["ground_truth"])
    np.testing.assert_allclose(gt, obs["ground_truth"], rtol=0, atol=1e-5)  # measured 1.9e-6 (a fresh velocity: 1.7e-3)


def test_cheetah_rests_at_pybullet_height_until_it_buckles(cheetah):
    """Zero action for 100 decisions from the srl start: PyBullet's cheetah (the original's code path) lands and rests
    at a torso height of 0.3038 m; the shipped MJX cheetah lands at the same height and stays within 5 mm of it for
    decisions 10..40. Then it sinks (below 0.3 from ~43) and its back foot flips (~80): it rests at 0.2514
    (BENCHMARKS.md, "Parity": no MuJoCo contact, solver or integrator setting holds PyBullet's rest), on its feet,
    not on the floor."""
    import mujoco

    from envs_bullet.torque import TorqueBulletEnv

    env, reset, step_trace = cheetah
    state, zero = reset(jax.random.PRNGKey(0)), jnp.zeros(6)
    bullet = TorqueBulletEnv("cheetah", render=False)
    bullet.reset()
    torso = mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_BODY, "torso")
    z0 = float(env.mj_model.body_pos[torso][2])  # torso z = z0 + rootz
    z_mjx, z_bullet = [], []
    for _ in range(100):
        state, _ = step_trace(state, zero)
        bullet.step(np.zeros(6, np.float32))
        z_mjx.append(float(state.pipeline_state.qpos[1]) + z0)
        z_bullet.append(float(bullet.get_state()[0][1]) + z0)
    bullet.close()
    z_mjx, z_bullet = np.array(z_mjx), np.array(z_bullet)
    np.testing.assert_allclose(z_bullet[9:], 0.3038, atol=1e-3)  # decisions 10..100
    assert np.abs(z_mjx[9:40] - z_bullet[9:40]).max() < 5e-3  # measured 3.5e-3 at decision 40
    assert z_mjx[9:].min() > 0.24  # after the buckle (0.2514 at decision 100) still on its feet


def test_options_are_checked():
    with pytest.raises(ValueError, match="joint_limits"):
        envs_mjx.make("pendulum", joint_limits="soft")
    with pytest.raises(ValueError, match="contacts"):
        envs_mjx.make("cheetah", contacts="ode")
    with pytest.raises(ValueError, match="link_damping"):
        envs_mjx.make("pendulum", link_damping=-1.0)
    with pytest.raises(ValueError, match="late_progress"):
        envs_mjx.make("pendulum", late_progress=False)  # the pendulum has no progress term
