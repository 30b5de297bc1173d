"""Cart-pole swing-up of XSRL (bullet_envs' InvertedPendulumSwingupBulletEnv), spec 2.1-2.6."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs_mjx.base import Controller, Offers, RandomStarts, Score, ScriptedTestset
from envs_mjx.physics import TorqueEnv

SRL_HINGE = 3.1415  # spec 2.5: the fixed start is 3.1415 (not exactly pi), slider 0, at rest


class Pendulum(TorqueEnv):
    """qpos = [slider x, hinge theta] (theta = 0 upright); one actuator: slider force 100 * a.

    By default it moves as PyBullet's pendulum (link damping, hard slider limit: ``envs_mjx.physics``);
    ``link_damping=0, joint_limits='mujoco'`` is plain MuJoCo."""

    xml = "pendulum.xml"
    track_body = "cart"  # spec 2.3: the camera tracks the cart x exactly

    def init_qpos_qvel(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        qpos = jnp.array([0.0, SRL_HINGE], jnp.float32)
        if self.config.mode == "task":  # spec 2.5: hinge 3.1415 + U(-0.3, 0.3), slider U(-0.8, 0.8)
            k1, k2 = jax.random.split(key)
            qpos = qpos + jnp.array([jax.random.uniform(k1, (), minval=-0.8, maxval=0.8),
                                     jax.random.uniform(k2, (), minval=-0.3, maxval=0.3)])
        return qpos, jnp.zeros(2, jnp.float32)

    def reward_terms(self, before: mjx.Data, after: mjx.Data, action: jax.Array) -> dict[str, jax.Array]:
        """spec 2.4: r = cos(theta) per physics step; no progress term."""
        return {"upright": jnp.cos(after.qpos[1])}

    def state_obs(self, data: mjx.Data) -> dict[str, jax.Array]:
        """spec 2.6: ground truth [x, vx, cos th, sin th, th_dot]; position [x, cos th, sin th]."""
        x, th = data.qpos[0], data.qpos[1]
        vx, thd = data.qvel[0], data.qvel[1]
        c, s = jnp.cos(th), jnp.sin(th)
        return {"ground_truth": jnp.stack([x, vx, c, s, thd]), "position": jnp.stack([x, c, s])}

    # ---- what the env offers (envs_mjx.base.Offers)
    @functools.cached_property
    def offers(self) -> Offers:
        return Offers(
            ground_truth=("x", "x_dot", "cos_theta", "sin_theta", "theta_dot"),
            position=("x", "cos_theta", "sin_theta"),
            score=Score("return", -312.0, 894.0),  # spec 6.7
            testset=ScriptedTestset(mode="task", decisions=100, controller=swingup_controller(self.mj_model),
                                    probe_rollouts=6),  # its task-mode reset is random: six rollouts to probe
            random_starts=RandomStarts(mode="task", options=(("task_horizon", 250), ("terminate_on_fall", False)),
                                       policy=True))  # spec 5: RAE-explor episodes of 250..281 decisions


def swingup_controller(model: mujoco.MjModel) -> Controller:
    """The test set's controller: energy pumping, the cart pushed against theta_dot cos(theta) until the pole has
    the energy of the top, with the pole's mass, centre of mass and inertia about the hinge read from ``model``."""
    pole = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "pole")
    m, lc = float(model.body_mass[pole]), float(model.body_ipos[pole][2])
    inertia = float(model.body_inertia[pole][1]) + m * lc**2  # about the hinge axis (y)
    g = -float(model.opt.gravity[2])

    def control(gt: np.ndarray, t: int) -> np.ndarray:
        x, xd, cos, sin, thd = gt
        energy = 0.5 * inertia * thd**2 + m * g * lc * (cos - 1.0)
        target = 2.0
        if t == 0:
            return np.ones(1, np.float32)
        a = -np.sign(thd * cos) * min(1.0, abs(target - energy)) * np.sign(target - energy) - 0.3 * x - 0.03 * xd
        return np.clip(np.array([a], np.float32), -1, 1)

    return control
