"""Half-cheetah of XSRL (bullet_envs' HalfCheetahBulletEnv), spec 2.1-2.6."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs_mjx.base import PHYSICS_DT, Offers, PhysicsInfo, RandomStarts, Score, ScriptedTestset
from envs_mjx.physics import CONTACTS, TorqueConfig, TorqueEnv

WALK_TARGET_X = 1000.0  # spec 2.4: walk target (1000, 0)
ALIVE_Z = (0.3, 2.0)  # spec 2.4: alive = +1 if 0.3 < z_torso < 2.0 else -1
LEGS = ("bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot")


class CheetahInfo(PhysicsInfo):
    """The cheetah's ``state.info``: the physics envs' keys and its feet contacts."""

    feet_contact: jax.Array  # float32[2]: the back and front foot touch the floor (1) or not (0)


@dataclasses.dataclass(frozen=True)
class CheetahConfig(TorqueConfig):
    substeps: int = 4  # spec 2.2: 0.0165 s in 4 sub-steps
    # PyBullet's link damping is on (TorqueConfig's 0.04: before the first contact and off the joint limits qpos
    # follows PyBullet's to 1e-6 after a decision, 2e-5 to 5e-3 without it); its hard limits and hard contacts are
    # options, not the default: MJX's soft contacts do not hold PyBullet's rest at zero action (the cheetah sinks
    # below 0.3 m after ~43 decisions and its back foot flips at ~80, to 0.252 m, with or without the damping), and
    # with the hard limits as well it sinks within 10 (BENCHMARKS.md, "Parity").
    joint_limits: str = "mujoco"
    contacts: str = "mujoco"  # 'bullet': hard floor contacts with Bullet's ERP 0.9 (envs_mjx.physics); 'mujoco'
    stale_link_poses: bool = True  # spec 2.4: the original reads link poses (and so velocities) a sub-step stale
    late_progress: bool = True  # spec 2.4: the original's progress term is one physics step late

    def __post_init__(self):
        super().__post_init__()
        if self.contacts not in CONTACTS:
            raise ValueError(f"unknown contacts {self.contacts!r}; valid: {list(CONTACTS)}")


class Cheetah(TorqueEnv):
    """qpos = [rootx, rootz, rooty, bthigh, bshin, bfoot, fthigh, fshin, ffoot]; 6 joint torques."""

    xml = "cheetah.xml"
    track_body = "torso"  # spec 2.3: the camera tracks the torso x exactly
    config_cls = CheetahConfig
    score_is_progress = True  # spec 6.6: the cheetah is scored by its accumulated progress

    def __init__(self, config: CheetahConfig):
        super().__init__(config)
        mj = self.mj_model
        self._torso = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, "torso")
        self._legs = np.array([mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, n) for n in LEGS])
        jnt = [mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, n) for n in LEGS]
        lo, hi = mj.jnt_range[jnt, 0], mj.jnt_range[jnt, 1]
        self._joint_mid = np.asarray((lo + hi) / 2, np.float32)
        self._joint_half = np.asarray((hi - lo) / 2, np.float32)
        self._feet = [mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("bfoot", "ffoot")]
        self._z0 = float(self._qpos0[1] + mj.body_pos[self._torso][2])  # torso z at reset (spec 2.6 z - z_init)
        # state_obs turns the torso's velocity by its orientation against rooty's angle: the torso must hang from
        # the world by rootx, rootz, rooty (qpos 0..2, rooty about +y) with no rotation of its own
        rooty = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, "rooty")
        if not (mj.body_parentid[self._torso] == 0 and np.allclose(mj.body_quat[self._torso], [1, 0, 0, 0])
                and mj.jnt_qposadr[rooty] == 2 and np.allclose(mj.jnt_axis[rooty], [0, 1, 0])):
            raise ValueError(f"{self.xml}: the torso must hang from the world by rootx, rootz, rooty (about +y)")

    def init_qpos_qvel(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        qpos = jnp.asarray(self._qpos0)
        if self.config.mode == "task":  # spec 2.5: each of the 6 joints U(-0.1, 0.1), zero velocity
            qpos = qpos.at[3:].add(jax.random.uniform(key, (6,), minval=-0.1, maxval=0.1))
        return qpos, jnp.zeros(self.mj_model.nv, jnp.float32)

    def _body_xy(self, data: mjx.Data) -> jax.Array:
        """spec 2.4: the original's body_xyz x/y = mean over its 17 'parts': the 16 PyBullet links of the robot
        (the 4 root links all sit at the torso origin, every leg body appears twice: its joint link and its body
        link, both at the body origin) and the floor (at the origin)."""
        xy = 4 * data.xpos[self._torso, :2] + 2 * data.xpos[self._legs, :2].sum(0)
        return xy / 17.0

    @property
    def late_terms(self) -> tuple[str, ...]:
        return ("progress",) if self.config.late_progress else ()

    def physics_info(self, data: mjx.Data) -> dict[str, jax.Array]:
        """``feet_contact``: float[2], whether the back and front foot touch the floor (1) or not (0)."""
        c = data.contact
        touch = c.dist < 0
        return {"feet_contact": jnp.stack([jnp.any(touch & ((c.geom1 == g) | (c.geom2 == g)))
                                           for g in self._feet]).astype(jnp.float32)}

    def reward_terms(self, before: mjx.Data, after: mjx.Data, action: jax.Array) -> dict[str, jax.Array]:
        """spec 2.4: alive + progress + electricity cost, progress = potential_t - potential_{t-1} with
        potential = -dist(body_xy, target) / dt, computed without cancellation."""
        p0, p1 = self._body_xy(before), self._body_xy(after)
        # d1 - d0 = (d1^2 - d0^2) / (d1 + d0), d^2 = (X - x)^2 + y^2
        d0 = jnp.hypot(WALK_TARGET_X - p0[0], p0[1])
        d1 = jnp.hypot(WALK_TARGET_X - p1[0], p1[1])
        dd = ((p0[0] - p1[0]) * (2 * WALK_TARGET_X - p0[0] - p1[0]) + (p1[1] - p0[1]) * (p1[1] + p0[1])) / (d0 + d1)
        progress = -dd / PHYSICS_DT
        z = after.xpos[self._torso, 2]
        alive = jnp.where((z > ALIVE_Z[0]) & (z < ALIVE_Z[1]), 1.0, -1.0)
        electricity = -0.1 * jnp.mean(action * action)
        return {"alive": alive, "progress": progress, "electricity": electricity}

    def terminated(self, data: mjx.Data) -> jax.Array:
        """spec 2.4: in RL (doneAlive) the episode ends when alive < 0."""
        z = data.xpos[self._torso, 2]
        return ~((z > ALIVE_Z[0]) & (z < ALIVE_Z[1]))

    def state_obs(self, data: mjx.Data) -> dict[str, jax.Array]:
        """spec 2.6: 18-d ground truth [z - z0, 0.3 v (rotated by -yaw), roll, pitch] + per joint
        (2 (q - mid) / (hi - lo), 0.1 qdot), clipped to +-5 as pybullet_envs does."""
        z = data.xpos[self._torso, 2]
        v = jnp.array([data.qvel[0], 0.0, data.qvel[1]])  # torso origin = its COM; planar, yaw = 0
        if self.config.stale_link_poses:
            # PyBullet's link velocity read without forward kinematics: the current velocity in the link's frame,
            # turned to the world by the link's stale orientation (one sub-step's pitch change behind)
            c, s = jnp.cos(data.qpos[2]), jnp.sin(data.qpos[2])
            fresh = jnp.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # rotation about y by rooty
            v = data.xmat[self._torso] @ (fresh.T @ v)
        roll, pitch, _ = _rpy(data.xquat[self._torso])
        q, qd = data.qpos[3:], data.qvel[3:]
        joints = jnp.stack([(q - self._joint_mid) / self._joint_half, 0.1 * qd], -1).reshape(-1)
        gt = jnp.concatenate([jnp.stack([z - self._z0]), 0.3 * v, jnp.stack([roll, pitch]), joints])
        return {"ground_truth": jnp.clip(gt, -5.0, 5.0)}

    # ---- what the env offers (envs_mjx.base.Offers)
    @functools.cached_property
    def offers(self) -> Offers:
        return Offers(
            ground_truth=("z", "vx", "vy", "vz", "roll", "pitch") + tuple(f"{leg}_{q}" for leg in LEGS
                                                                           for q in ("pos", "vel")),
            score=Score("accumulated progress", 7.6, 2646.0),  # spec 6.7
            testset=ScriptedTestset(mode="srl", decisions=100, controller=gait),
            random_starts=RandomStarts(mode="task", options=(("task_horizon", 250), ("terminate_on_fall", False)),
                                       policy=True))  # spec 5: RAE-explor episodes of 250..281 decisions


def gait(gt: np.ndarray, t: int) -> np.ndarray:
    """The test set's controller: a sinusoidal gait, back and front legs in anti-phase, about 1.5 strides per
    second."""
    phase = 2 * np.pi * 0.1 * t
    offsets = np.array([0.0, 0.6, 1.2, np.pi, np.pi + 0.6, np.pi + 1.2])
    return (0.8 * np.sin(phase + offsets)).astype(np.float32)


def _rpy(q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Roll, pitch, yaw of a (w, x, y, z) quaternion as pybullet.getEulerFromQuaternion computes them."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    sarg = jnp.clip(-2 * (x * z - w * y), -1.0, 1.0)
    roll = jnp.arctan2(2 * (y * z + w * x), w * w - x * x - y * y + z * z)
    pitch = jnp.arcsin(sarg)
    yaw = jnp.arctan2(2 * (x * y + w * z), w * w + x * x - y * y - z * z)
    return roll, pitch, yaw
