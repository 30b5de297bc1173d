"""The PyBullet originals of the pendulum and cheetah (envs_bullet.torque) against the MJX envs (CPU, short).

What must hold exactly: both engines read the same MJCF file identically (masses, inertias, joints, geoms,
actuators, camera, to 1e-6), the initial frames' silhouettes agree (IoU >= 0.9 at 96x96), and one decision of the
pendulum (no contacts) agrees to float32 precision once PyBullet's default link damping is accounted for.
The full comparison (trajectories, rewards, images) is ``scripts/parity_torque.py``.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pybullet  # noqa: F401  (pinned in the lock file: a missing one is an error, not a skip)
import envs_mjx
from conftest import UNCHECKED
from envs_bullet import model_parity, torque

NAMES = ["pendulum", "cheetah"]


@pytest.fixture(scope="module", params=NAMES)
def parity(request):
    return request.param, model_parity.model_parity(request.param, num_configs=2)


# ---------------------------------------------------------------------------------------------------- model parity
REQUIRED = ("body_mass", "body_inertia", "body_inertial_pos", "body_inertial_rot", "total_mass", "joint_type",
            "joint_range", "joint_damping", "joint_friction", "joint_armature", "joint_stiffness", "joint_axis_world",
            "joint_anchor_world", "body_frame_pos", "body_frame_rot", "body_com", "geom_size",
            "geom_surface_distance", "geom_visual_pos", "geom_visual_rot", "actuator_joint", "actuator_gain",
            "actuator_ctrlrange", "actuator_count", "timestep", "substeps", "gravity", "floor_height")


def test_model_parity_exact(parity):
    name, rep = parity
    missing = [k for k in REQUIRED if k not in rep["checks"]]
    assert not missing, f"{name}: checks not run: {missing}"
    bad = {k: v["max_abs_err"] for k, v in rep["checks"].items() if not v["ok"]}
    assert not bad, f"{name}: engines disagree beyond {rep['tol']}: {bad}"
    if name == "cheetah":
        assert rep["checks"]["floor_friction"]["ok"]  # Bullet's product 0.4 x 0.8 = MuJoCo's floor 0.32


def test_camera_pose(parity):
    name, rep = parity
    for k in ("camera_pos", "camera_rot", "camera_focal", "camera_aspect", "render_size", "image_size"):
        assert rep["checks"][k]["ok"], (name, k, rep["checks"][k])
    assert rep["checks"]["camera_pos"]["n"] >= 3  # the reset state and moved states (tracking)


def test_view_matrix_tracks_the_body():
    env = torque.TorqueBulletEnv("cheetah", render=False)
    env.reset()
    q = np.zeros(env.nq)
    q[0], q[1] = 0.7, -0.2
    env.set_state(q, np.zeros(env.nq))
    eye, rot = model_parity.view_to_pose(env.view_matrix())
    torso = env._link_pos(env._track)
    np.testing.assert_allclose(eye, [torso[0], torso[1] - 2.0, 1.0], atol=1e-6)  # spec 2.3
    np.testing.assert_allclose(rot, [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-6)  # columns: x, up = z, back = -y
    env.close()


# ----------------------------------------------------------------------------------------------- env contract
def test_errors_name_mode_action():
    with pytest.raises(ValueError, match="unknown env"):
        torque.TorqueBulletEnv("hopper")
    with pytest.raises(ValueError, match="unknown mode"):
        torque.TorqueBulletEnv("pendulum", mode="rl")
    env = torque.TorqueBulletEnv("pendulum", render=False)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1))
    env.reset()
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        env.step(np.array([1.5]))
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="shape"):
        env.set_state(np.zeros(3), np.zeros(3))
    env.close()


@pytest.mark.parametrize("name", NAMES)
def test_obs_contract_and_state_roundtrip(name):
    env = torque.TorqueBulletEnv(name, mode="task", seed=3)
    obs = env.reset()
    mj = envs_mjx.make(name)
    sizes = mj.observation_size
    assert set(obs) == set(sizes)
    for k, shape in sizes.items():
        assert obs[k].shape == shape, (k, obs[k].shape, shape)
    assert obs["pixels"].dtype == np.uint8 and obs["ground_truth"].dtype == np.float32
    q0, v0 = env.get_state()
    assert q0.shape == (mj.mj_model.nq,) and np.any(q0 != 0)  # task mode: random start
    obs, r, done, info = env.step(np.full(env.action_size, 0.3))
    assert np.isfinite(r) and not done and obs["time"][0] == 1
    assert {"score", "progress", "episode_return", "steps", "truncation"} <= set(info)
    q, v = env.get_state()
    env.set_state(q0, v0)
    np.testing.assert_allclose(np.concatenate(env.get_state()), np.concatenate([q0, v0]), atol=1e-12)
    env.close()


def test_cheetah_deterministic_repeat():
    """deterministicOverlappingPairs (default): the same actions give the same trajectory through contacts."""
    env = torque.TorqueBulletEnv("cheetah", render=False)
    acts = np.random.RandomState(0).uniform(-1, 1, (12, 6))
    traj = []
    for _ in range(2):
        env.reset()
        run = []
        for a in acts:
            env.step(a)
            run.append(np.concatenate(env.get_state()))
        traj.append(np.asarray(run))
    assert np.abs(traj[0][:, 1]).max() > 0.3  # it fell onto the floor: contacts happened
    np.testing.assert_array_equal(traj[0], traj[1])
    env.close()


# ------------------------------------------------------------------------------------------------------ images
REFERENCE = os.path.join(os.path.dirname(__file__), "data", "reference")


@pytest.mark.parametrize("name", NAMES)
def test_initial_frame_is_the_originals(name):
    """The env's first observation frame equals the original's (tests/data/reference, 64x64 upscaled 4x)."""
    path = os.path.join(REFERENCE, f"{name}_init.png")
    assert os.path.isfile(path), f"reference frame {path} is missing (it must not be skipped)"
    import imageio.v2 as imageio
    ref = imageio.imread(path)[::4, ::4, :3]
    env = torque.TorqueBulletEnv(name)
    obs = env.reset()
    np.testing.assert_array_equal(obs["pixels"][:3].transpose(1, 2, 0), ref)
    np.testing.assert_array_equal(obs["pixels"][:3], obs["pixels"][6:])  # the reset frame, repeated
    env.close()


@pytest.mark.parametrize("name", NAMES)
def test_initial_silhouette_iou(name):
    """Our renderer's geom-id mask against PyBullet's segmentation mask, initial frame, 96x96."""
    mj = envs_mjx.make(name)
    state = jax.jit(mj.reset)(jax.random.PRNGKey(0))
    _, seg = jax.jit(mj.render_full)(state.pipeline_state)
    seg = np.asarray(seg)
    ours = (seg >= 0) & (seg != 0)  # geom 0 is the floor
    env = torque.TorqueBulletEnv(name)
    env.reset()
    rgb, mask = env.render_full()
    assert rgb.shape == (96, 96, 3) and mask.shape == (96, 96)
    iou = (ours & mask).sum() / (ours | mask).sum()
    assert iou >= 0.9, f"{name}: silhouette IoU {iou:.3f}"
    env.close()


# ------------------------------------------------------------------------------------------- pendulum, one step
# The two engines integrate the same way (semi-implicit Euler, 0.0165 s, no contacts): without PyBullet's link
# damping they differ only by MJX's float32 arithmetic and PyBullet's float32 reading of the XML numbers
# (measured after one decision: <= 1.8e-7 in qpos, <= 3.8e-7 in qvel); PyBullet's default link damping (0.04, kept
# as in the original) is then the whole gap (1e-3 .. 6e-2 in qvel from these states), and emulating it on the MJX
# side closes it to the same precision. Tolerance: ~10 float32 ulps of the largest coordinate (|theta| ~ 3, |v| ~ 6).
TIGHT_QPOS, TIGHT_QVEL = 2e-6, 5e-6
STATES = [([0.0, torque.SRL_HINGE], [0.0, 0.0]), ([0.3, 2.0], [0.8, -3.0]), ([-0.5, 0.4], [-1.2, 6.0])]


_JIT: dict = {}


def _mjx_one_step(env, qpos, qvel, action):
    if id(env) not in _JIT:
        _JIT[id(env)] = (jax.jit(env.state_at), jax.jit(env.step))
    state_at, step = _JIT[id(env)]
    out = step(state_at(jnp.asarray(qpos), jnp.asarray(qvel)), jnp.asarray(action, jnp.float32))
    return np.asarray(out.pipeline_state.qpos, np.float64), np.asarray(out.pipeline_state.qvel, np.float64), \
        float(out.reward)


def _bullet_one_step(env, qpos, qvel, action):
    env.reset()
    env.set_state(qpos, qvel)
    _, r, _, _ = env.step(np.asarray(action))
    q, v = env.get_state()
    return q, v, r


def test_pendulum_one_step_agreement():
    # physics and reward only (no frames to render): PyBullet's link damping and hard limits (the default) and not
    shipped = envs_mjx.make("pendulum", pixels=False, **UNCHECKED)
    plain = envs_mjx.make("pendulum", pixels=False, link_damping=0.0, joint_limits="mujoco", **UNCHECKED)
    original = torque.TorqueBulletEnv("pendulum", render=False)
    undamped = torque.TorqueBulletEnv("pendulum", render=False, link_damping=0.0)
    for (qpos, qvel), a in zip(STATES, ([0.7], [-0.4], [1.0])):
        qs, vs, rs = _mjx_one_step(shipped, qpos, qvel, a)
        qp, vp, rp = _mjx_one_step(plain, qpos, qvel, a)
        qo, vo, ro = _bullet_one_step(original, qpos, qvel, a)
        qu, vu, ru = _bullet_one_step(undamped, qpos, qvel, a)
        # the integrators agree (no damping on either side)
        np.testing.assert_allclose(qp, qu, atol=TIGHT_QPOS, rtol=0)
        np.testing.assert_allclose(vp, vu, atol=TIGHT_QVEL, rtol=0)
        assert abs(rp - ru) < 4 * TIGHT_QPOS
        # the original (damped) against the shipped env (damping emulated)
        np.testing.assert_allclose(qs, qo, atol=TIGHT_QPOS, rtol=0)
        np.testing.assert_allclose(vs, vo, atol=TIGHT_QVEL, rtol=0)
        assert abs(rs - ro) < 4 * TIGHT_QPOS
        assert np.abs(vs - vp).max() > 1e-3  # the damping matters at these states
    original.close()
    undamped.close()


# ----------------------------------------------------------------------------------- pendulum, 50 decisions
PENDULUM_TOL = 1e-5  # qpos RMSE over decisions 1..50 (measured: ~1e-6; float32 MJX against float64 PyBullet)


@pytest.mark.parametrize("seq", ["zero", "sinusoid"])
def test_pendulum_50_decisions_match_pybullet(seq):
    """The shipped MJX pendulum follows PyBullet's for 50 decisions of the same actions from the same start."""
    steps = 50
    t = np.arange(steps)
    acts = np.zeros((steps, 1), np.float32) if seq == "zero" else \
        (0.3 * np.cos(2 * np.pi * t / 20))[:, None].astype(np.float32)
    env = envs_mjx.make("pendulum", pixels=False, **UNCHECKED)
    step = jax.jit(env.step)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    bullet = torque.TorqueBulletEnv("pendulum", render=False)
    bullet.reset()
    err, rew = [], []
    for a in acts:
        state = step(state, jnp.asarray(a))
        _, r, _, _ = bullet.step(a)
        err.append(np.asarray(state.pipeline_state.qpos, np.float64) - bullet.get_state()[0])
        rew.append(float(state.reward) - r)
    bullet.close()
    rmse = float(np.sqrt(np.mean(np.square(err))))
    assert rmse <= PENDULUM_TOL, f"{seq}: qpos RMSE {rmse:.2e} over {steps} decisions"
    assert np.abs(rew).max() < 1e-4
    assert np.abs(np.asarray(err)).max() < 1e-4
    if seq == "sinusoid":  # not vacuous: the cart moved and the damping mattered (PyBullet undamped is far)
        assert abs(float(state.pipeline_state.qpos[0])) > 0.01
