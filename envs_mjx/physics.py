"""PyBullet's dynamics on MJX: the pendulum and the cheetah move as the originals do (issue: faithful by default).

The original envs run on PyBullet (btMultiBody, sequential-impulse solver); the MJCF file both engines read is the
same, but three things of PyBullet are not in the file and MuJoCo does not do them by itself:

- **link damping**: btMultiBody adds to every link, inside its articulated-body pass, the drag
  ``f = -m v (k + k |v|)`` and ``tau = -I w (k + k |w|)`` (v: the link's COM velocity, w: its angular velocity,
  both in the link's inertial frame, I: its principal inertia; ``linearDamping = angularDamping = k = 0.04``,
  PyBullet's default, which the original keeps), computed from the velocities at the start of each sub-step.
  Here it is the same force applied as ``xfrc_applied`` at each body's COM, from the same velocities
  (:func:`damping_xfrc`); MuJoCo turns it into generalised forces exactly as Bullet's ABA does;
- **hard one-sided joint limits**: Bullet's ``btMultiBodyJointLimitConstraint`` makes a row only for a joint
  already past its limit at the start of a step and asks for the velocity ``erp x violation / dt`` out of it
  (erp 0.2), with a non-negative impulse. MuJoCo's limit is a unilateral constraint too, active past the limit;
  with direct ``solref`` ``(-K, -B)``, ``B = 1 / dt`` and ``K = erp / dt^2`` and impedance ~1 its reference
  acceleration gives exactly that velocity (:func:`bullet_limit_solref`);
- **contacts**: Bullet's contact rows (ERP 0.9, restitution 0.5 x 0 = 0, friction 0.4 x 0.8) stop the normal
  velocity within one sub-step and push penetration out at 0.9 x depth / dt; MuJoCo's default contacts are soft
  (solref 0.02 s time constant) and sink. :func:`bullet_contact_solref` gives the floor contacts the hard
  reference of Bullet's rows.

:func:`bullet_step` is one MJX sub-step with the damping forces computed from the same forward pass as the
step (no second kinematics pass). The pendulum has the damping and the hard limits by default (it then follows
PyBullet's to ~1e-6 in qpos over 250 decisions off the limits); the cheetah has the damping by default and the hard
limits and contacts as options (``CheetahConfig``: with them it sinks below PyBullet's rest height at zero action
sooner than without).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

BULLET_LINK_DAMPING = 0.04  # btMultiBody's default linearDamping = angularDamping (the original keeps it)
BULLET_LIMIT_ERP = 0.2  # PyBullet's ERP of non-contact constraints (joint limits)
BULLET_CONTACT_ERP = 0.9  # the original's setDefaultContactERP(0.9)
JOINT_LIMITS = ("bullet", "mujoco")  # 'mujoco': the model file's soft limits (MuJoCo's default solref)
CONTACTS = ("bullet", "mujoco")


def damping_xfrc(model: mjx.Model, d: mjx.Data, k: float) -> jax.Array:
    """float[nbody, 6] body forces (force, torque at the COM) of btMultiBody's link damping with coefficient ``k``,
    from ``d.cvel`` (``d`` after ``mjx.fwd_position`` and ``mjx.fwd_velocity``)."""
    rot, lin = d.cvel[:, :3], d.cvel[:, 3:]
    v = lin + jnp.cross(rot, d.xipos - d.subtree_com[model.body_rootid])  # velocity of each body's COM
    w_local = jnp.einsum("bji,bj->bi", d.ximat, rot)
    speed_v = jnp.linalg.norm(v, axis=-1, keepdims=True)
    speed_w = jnp.linalg.norm(w_local, axis=-1, keepdims=True)
    force = -model.body_mass[:, None] * v * (k + k * speed_v)
    torque = -jnp.einsum("bij,bj->bi", d.ximat, model.body_inertia * w_local * (k + k * speed_w))
    return jnp.concatenate([force, torque], -1).at[0].set(0.0)


def bullet_step(model: mjx.Model, d: mjx.Data, link_damping: float) -> mjx.Data:
    """One MJX sub-step (``mjx.step`` with the Euler integrator) plus PyBullet's link damping computed from the
    step's own forward pass. The model has no sensors and no joint damping (``EULERDAMP`` is disabled)."""
    d = mjx.fwd_position(model, d)
    d = mjx.fwd_velocity(model, d)
    if link_damping > 0:
        d = d.replace(xfrc_applied=damping_xfrc(model, d, link_damping))
    d = mjx.fwd_actuation(model, d)
    d = mjx.fwd_acceleration(model, d)
    if d._impl.efc_J.size == 0:  # noqa: SLF001  (as mjx.forward: no constraint rows in this model)
        d = d.replace(qacc=d.qacc_smooth)
    else:
        d = mjx.solve(model, d)
    return mjx.euler(model, d)


def bullet_limit_solref(timestep: float, erp: float = BULLET_LIMIT_ERP,
                        dmax: float = 0.9999) -> tuple[np.ndarray, np.ndarray]:
    """``solref``/``solimp`` of a hard limit that sets the velocity into the limit to ``-erp x violation / dt``.

    MuJoCo's reference acceleration is ``-B v - K imp r``; a velocity ``v + dt a = -erp r / dt`` needs
    ``B = 1 / dt`` and ``K imp = erp / dt^2``. Direct (negative) solref gives ``B = -solref[1] / dmax`` and
    ``K = -solref[0] / dmax^2`` at impedance ``dmax`` (solimp with equal ends: constant impedance)."""
    k, b = erp / timestep**2, 1.0 / timestep
    return np.array([-k * dmax, -b * dmax]), np.array([dmax, dmax, 0.001, 0.5, 2.0])


def bullet_contact_solref(timestep: float, erp: float = BULLET_CONTACT_ERP,
                          dmax: float = 0.9999) -> tuple[np.ndarray, np.ndarray]:
    """``solref``/``solimp`` of hard contacts with Bullet's contact ERP (see :func:`bullet_limit_solref`)."""
    return bullet_limit_solref(timestep, erp, dmax)


def apply_bullet_model(mj: mujoco.MjModel, joint_limits: str, contacts: str | None = None,
                       contact_erp: float = BULLET_CONTACT_ERP, contact_dmax: float = 0.9999) -> None:
    """Sets the limit (and contact) parameters of ``mj`` in place for PyBullet's behaviour."""
    if joint_limits not in JOINT_LIMITS:
        raise ValueError(f"unknown joint_limits {joint_limits!r}; valid: {list(JOINT_LIMITS)}")
    if joint_limits == "bullet":
        solref, solimp = bullet_limit_solref(mj.opt.timestep)
        for j in range(mj.njnt):
            if mj.jnt_limited[j]:
                mj.jnt_solref[j], mj.jnt_solimp[j] = solref, solimp
    if contacts is None:
        return
    if contacts not in CONTACTS:
        raise ValueError(f"unknown contacts {contacts!r}; valid: {list(CONTACTS)}")
    if contacts == "bullet":
        solref, solimp = bullet_contact_solref(mj.opt.timestep, contact_erp, contact_dmax)
        for g in range(mj.ngeom):
            mj.geom_solref[g], mj.geom_solimp[g] = solref, solimp


# ------------------------------------------------------------------------------------------------ the env classes
from envs_mjx.base import EnvConfig, PixelEnv  # noqa: E402  (base does not import this module)


@dataclasses.dataclass(frozen=True)
class TorqueConfig(EnvConfig):
    """Options of the PyBullet-like torque envs (pendulum, cheetah); each names one change from plain MuJoCo."""

    link_damping: float = BULLET_LINK_DAMPING  # PyBullet's per-link drag coefficient; 0: none (plain MuJoCo)
    joint_limits: str = "bullet"  # 'bullet': hard one-sided limits (ERP 0.2); 'mujoco': the file's soft limits
    stale_link_poses: bool = False  # body poses lag one sub-step behind the joints (PyBullet read without FK)

    def __post_init__(self):
        super().__post_init__()
        if not self.link_damping >= 0:
            raise ValueError(f"link_damping must be >= 0, got {self.link_damping}")
        if self.joint_limits not in JOINT_LIMITS:
            raise ValueError(f"unknown joint_limits {self.joint_limits!r}; valid: {list(JOINT_LIMITS)}")


class TorqueEnv(PixelEnv):
    """A :class:`PixelEnv` with PyBullet's link damping, joint limits (and the subclass's contacts)."""

    config_cls = TorqueConfig

    def __init__(self, config: TorqueConfig):
        super().__init__(config)
        mj = self.mj_model
        apply_bullet_model(mj, config.joint_limits, getattr(config, "contacts", None))
        if config.link_damping > 0:  # bullet_step's Euler: no joint damping to integrate implicitly
            if np.any(mj.dof_damping != 0):
                raise ValueError("link_damping needs a model without joint damping")
            mj.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
        self.model = mjx.put_model(mj, impl="jax")

    def physics_substep(self, data: mjx.Data) -> mjx.Data:
        if self.config.link_damping > 0:
            return bullet_step(self.model, data, self.config.link_damping)
        return mjx.step(self.model, data)

    @property
    def fresh_link_poses(self) -> bool:
        return not self.config.stale_link_poses
