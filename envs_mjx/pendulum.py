"""Cart-pole swing-up of XSRL (bullet_envs' InvertedPendulumSwingupBulletEnv), spec 2.1-2.6."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx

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
