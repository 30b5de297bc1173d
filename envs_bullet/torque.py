"""The original pendulum swing-up and half-cheetah on PyBullet, built from the MJCF files the MJX envs use.

``TorqueBulletEnv(name, mode)`` rebuilds bullet_envs' ``InvertedPendulumSwingupBulletEnv`` and
``HalfCheetahBulletEnv`` as the XSRL scripts drive them (spec 2.1-2.6), but loads ``envs_mjx/assets/{name}.xml``,
the very file MuJoCo/MJX reads, so both engines simulate one model:

- scene (bullet_envs' ``SinglePlayerStadiumScene``): gravity 9.8, ``setDefaultContactERP(0.9)``,
  ``fixedTimeStep=0.0165`` with ``numSubSteps`` 1 (pendulum) / 4 (cheetah), ``numSolverIterations=5``; the floor is
  pybullet_data's ``plane_stadium.sdf`` (lateral friction 0.8, restitution 0.5, rgba (1, 1, 1, 0.8)); the floor
  plane of our MJCF file is removed (PyBullet loads it as a body of its own), the pendulum's rail stays;
- robot: ``loadMJCF`` with ``URDF_USE_SELF_COLLISION | URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS``, every motor
  off (``POSITION_CONTROL``, force 0), body links' lateral friction 0.4, then torque control at every physics step:
  slider force ``100 clip(a)``, cheetah torques ``0.9 power_coef clip(a)`` with power_coef (120, 90, 60, 140, 60, 30);
  PyBullet's default link damping (``linearDamping = angularDamping = 0.04``, velocity-dependent, see
  ``BULLET_LINK_DAMPING``) is kept, as in the original (``link_damping`` overrides it for parity studies);
- one decision: the action for 4 physics steps, 96x96 TinyRenderer frames (camera of spec 2.3) after repeats 2, 3
  and 4, each resized to 64x64 with ``cv2.INTER_CUBIC``, stacked oldest first into ``pixels: uint8[9, 64, 64]``;
  reward = 4 x the reward of the last physics step (pendulum cos(theta); cheetah alive + progress + electricity);
- the state observations of spec 2.6 (``ground_truth``, pendulum ``position``) and ``time``, as ``envs_mjx``.

``deterministic=True`` (default) sets ``deterministicOverlappingPairs=1``: the original, without it, is not
repeatable once the cheetah touches the floor (spec 13). Resets go through ``restoreState`` of the state saved
after loading, as the original's do.

The generalised coordinates are MuJoCo's: ``get_state() -> (qpos, qvel)`` and ``set_state(qpos, qvel)`` use the
joint order of the MJCF file (pendulum [slider, hinge]; cheetah [rootx, rootz, rooty, bthigh, bshin, bfoot,
fthigh, fshin, ffoot]), so a parity run can start both engines from the same state.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import sys

import numpy as np
import pybullet as p
import pybullet_data

MODES = ("srl", "task")
PHYSICS_DT = 0.0165  # spec 2.2
GRAVITY = 9.8
BULLET_LINK_DAMPING = 0.04  # btMultiBody's default linear/angular damping (envs_mjx.physics emulates it on MJX)
FLOOR_SDF = "plane_stadium.sdf"
FLOOR_FRICTION, FLOOR_RESTITUTION, FLOOR_RGBA = 0.8, 0.5, (1.0, 1.0, 1.0, 0.8)  # spec 2.2 (scene_stadium)
BODY_FRICTION = 0.4  # bullet_envs' half_cheetah.xml (and the body geoms of our file)
CAMERA_DISTANCE, CAMERA_FOV, CAMERA_NEAR, CAMERA_FAR = 3.0, 60.0, 0.1, 100.0  # spec 2.3
CHEETAH_POWER = 0.9
CHEETAH_POWER_COEF = (120.0, 90.0, 60.0, 140.0, 60.0, 30.0)  # bthigh, bshin, bfoot, fthigh, fshin, ffoot
PENDULUM_FORCE = 100.0
WALK_TARGET_X = 1000.0
ALIVE_Z = (0.3, 2.0)
SRL_HINGE = 3.1415


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """What differs between the two robots."""

    xml: str
    joints: tuple[str, ...]  # PyBullet joints that are MuJoCo's qpos, in MJCF order
    actuated: tuple[str, ...]  # joints driven by the action, in action order
    gains: tuple[float, ...]  # torque (force) per unit action
    substeps: int
    track: str  # link whose x (and y) the camera follows
    target_y: float | None  # camera target y: fixed (pendulum) or None = tracked link y + 1 (cheetah)


SPECS = {
    "pendulum": ModelSpec("pendulum.xml", ("slider", "hinge"), ("slider",), (PENDULUM_FORCE,), 1, "cart", 1.5),
    "cheetah": ModelSpec("cheetah.xml",
                         ("rootx", "rootz", "rooty", "bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"),
                         ("bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"),
                         tuple(CHEETAH_POWER * c for c in CHEETAH_POWER_COEF), 4, "torso", None),
}


def names() -> list[str]:
    return sorted(SPECS)


def asset_path(name: str) -> str:
    """The MJCF file of env ``name``: ``envs_mjx/assets/{name}.xml`` (shared with the MJX envs)."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return os.path.join(here, "envs_mjx", "assets", SPECS[name].xml)


def _resize(img: np.ndarray, size: int) -> np.ndarray:
    import cv2  # the original's resize (spec 2.3); opencv-python-headless

    return cv2.resize(img, (size, size), interpolation=cv2.INTER_CUBIC)


class BulletClient:
    """A DIRECT-mode PyBullet client: ``client.f(...)`` is ``pybullet.f(..., physicsClientId=client.id)``."""

    def __init__(self):
        self.id = p.connect(p.DIRECT)

    def __getattr__(self, name):
        attr = getattr(p, name)
        return functools.partial(attr, physicsClientId=self.id) if callable(attr) else attr

    def disconnect(self) -> None:
        if self.id >= 0:
            p.disconnect(physicsClientId=self.id)
            self.id = -1


@contextlib.contextmanager
def _quiet_stdout():
    """Silences PyBullet's C-level prints (``argv[0]=``, the importer's "unhandled root element 'camera'" warning,
    harmless: the camera is the env's own) while connecting and loading."""
    fd = 1  # the C library's stdout, whatever Python's sys.stdout is
    try:
        sys.stdout.flush()
        saved = os.dup(fd)
    except (OSError, ValueError):  # no file descriptor 1: nothing to silence
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


def _rpy(quat_xyzw) -> tuple[float, float, float]:
    return tuple(p.getEulerFromQuaternion(quat_xyzw))


class TorqueBulletEnv:
    """The original pendulum / cheetah on PyBullet (numpy in and out). See the module docstring.

    Args:
      name: 'pendulum' or 'cheetah'.
      mode: 'srl' (fixed initial state, horizon ``srl_horizon``) or 'task' (random initial states of spec 2.5,
        horizon ``task_horizon``, the cheetah's alive rule ends an episode when ``terminate_on_fall``).
      seed: seed of the env's numpy RNG (task-mode initial states).
      render: False skips the frames (``pixels`` are then zeros): physics-only runs.
      deterministic: ``deterministicOverlappingPairs=1`` (see the module docstring).
      link_damping: None keeps PyBullet's default link damping (0.04, the original); a number sets
        ``linearDamping`` and ``angularDamping`` of every link (0 = undamped, as MuJoCo).
      stale_link_poses: read link poses as the original does, without PyBullet's forward-kinematics refresh (they
        lag one physics sub-step behind the joints, and so do the colliders of the next step); None: the
        cheetah's original readout (True), the pendulum's joint-state readout (False).
      late_progress: the cheetah's progress term one physics step late, as the original's (0 on the first step
        after a reset).
    """

    def __init__(self, name: str, mode: str = "srl", seed: int = 0, *, render: bool = True,
                 deterministic: bool = True, link_damping: float | None = None, srl_horizon: int = 500,
                 task_horizon: int = 250, terminate_on_fall: bool = True, action_repeat: int = 4, n_stack: int = 3,
                 render_size: int = 96, image_size: int = 64, stale_link_poses: bool | None = None,
                 late_progress: bool = True):
        if name not in SPECS:
            raise ValueError(f"unknown env {name!r}; valid names: {names()}")
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; valid modes: {list(MODES)}")
        if not 1 <= n_stack <= action_repeat:
            raise ValueError(f"need 1 <= n_stack ({n_stack}) <= action_repeat ({action_repeat})")
        if link_damping is not None and link_damping < 0:
            raise ValueError(f"link_damping must be >= 0 or None, got {link_damping}")
        self.name, self.mode, self.spec = name, mode, SPECS[name]
        self.render_enabled, self.deterministic, self.link_damping = render, deterministic, link_damping
        self.stale_link_poses = (name == "cheetah") if stale_link_poses is None else bool(stale_link_poses)
        self._fk = int(not self.stale_link_poses)
        self.late_progress = late_progress
        self.horizon = srl_horizon if mode == "srl" else task_horizon
        self.terminate_on_fall = terminate_on_fall
        self.action_repeat, self.n_stack = action_repeat, n_stack
        self.render_size, self.image_size = render_size, image_size
        self.rng = np.random.RandomState(seed)
        with _quiet_stdout():
            self._p = BulletClient()
            self._build()
        self._steps, self._score, self._return = 0, 0.0, 0.0
        self._obs = None

    # ------------------------------------------------------------------------------------------------------ set-up
    def _build(self) -> None:
        pb, spec = self._p, self.spec
        pb.setGravity(0, 0, -GRAVITY)
        pb.setDefaultContactERP(0.9)
        pb.setPhysicsEngineParameter(fixedTimeStep=PHYSICS_DT, numSolverIterations=5, numSubSteps=spec.substeps,
                                     deterministicOverlappingPairs=int(self.deterministic))
        self.floor = pb.loadSDF(os.path.join(pybullet_data.getDataPath(), FLOOR_SDF))[0]
        pb.changeDynamics(self.floor, -1, lateralFriction=FLOOR_FRICTION, restitution=FLOOR_RESTITUTION)
        pb.changeVisualShape(self.floor, -1, rgbaColor=list(FLOOR_RGBA))
        flags = p.URDF_USE_SELF_COLLISION | p.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS
        bodies = pb.loadMJCF(asset_path(self.name), flags=flags)
        self.statics = []
        robot = None
        for b in bodies:
            if pb.getBodyInfo(b)[0] == b"floor":  # our file's floor: the original's is plane_stadium.sdf
                pb.removeBody(b)
            elif pb.getNumJoints(b) > 0:
                robot = b
            else:
                self.statics.append(b)  # the pendulum's rail
        self.robot = robot
        self.num_links = pb.getNumJoints(robot)
        self._joint_index, self._link_index = {}, {}
        for j in range(self.num_links):
            info = pb.getJointInfo(robot, j)
            self._joint_index[info[1].decode()] = j
            self._link_index[info[12].decode()] = j
            # spec 2.1: every motor off before torque control (bullet_envs robot_bases)
            pb.setJointMotorControl2(robot, j, p.POSITION_CONTROL, positionGain=0.1, velocityGain=0.1, force=0)
            if self.name == "cheetah" and pb.getDynamicsInfo(robot, j)[0] > 0:  # the pendulum has no contacts
                pb.changeDynamics(robot, j, lateralFriction=BODY_FRICTION)
            if self.link_damping is not None:
                pb.changeDynamics(robot, j, linearDamping=self.link_damping, angularDamping=self.link_damping)
        self.q_joints = [self._joint_index[n] for n in spec.joints]
        self.act_joints = [self._joint_index[n] for n in spec.actuated]
        self.gains = np.asarray(spec.gains, np.float64)
        lim = [pb.getJointInfo(robot, j)[8:10] for j in self.act_joints]
        self._lo, self._hi = np.array([v[0] for v in lim]), np.array([v[1] for v in lim])
        self._track = self._link_index[spec.track]
        self._state0 = pb.saveState()
        self._z0 = np.asarray(pb.getLinkState(robot, self._track, computeForwardKinematics=1)[0])[2]

    def close(self) -> None:
        if self._p is not None:
            self._p.disconnect()
            self._p = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001  (at interpreter shutdown pybullet may be gone; it disconnects itself)
            pass

    # -------------------------------------------------------------------------------------------------- properties
    @property
    def client(self) -> BulletClient:
        return self._p

    @property
    def action_size(self) -> int:
        return len(self.act_joints)

    @property
    def nq(self) -> int:
        return len(self.q_joints)

    @property
    def dt(self) -> float:
        return PHYSICS_DT * self.action_repeat

    # ------------------------------------------------------------------------------------------------------- state
    def get_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) in MuJoCo's coordinates (the joint order of the MJCF file), float64."""
        st = self._p.getJointStates(self.robot, self.q_joints)
        return np.array([s[0] for s in st]), np.array([s[1] for s in st])

    def set_state(self, qpos, qvel) -> dict[str, np.ndarray]:
        """Puts the robot at (qpos, qvel) (MuJoCo's coordinates) and returns the observation of that state; the
        episode counters are not touched (call after ``reset`` to start an episode from a given state)."""
        qpos, qvel = np.asarray(qpos, np.float64), np.asarray(qvel, np.float64)
        if qpos.shape != (self.nq,) or qvel.shape != (self.nq,):
            raise ValueError(f"qpos and qvel must have shape ({self.nq},); got {qpos.shape} and {qvel.shape}")
        for j, q, v in zip(self.q_joints, qpos, qvel):
            self._p.resetJointState(self.robot, j, float(q), float(v))
        if self.stale_link_poses:  # resetJointState leaves the cached link poses (and colliders) where they were
            self._p.getLinkState(self.robot, 0, computeForwardKinematics=1)
        self._potential = self._read_potential = self._calc_potential()
        frame = self._frame()
        self._obs = self._make_obs([frame] * self.n_stack)
        return self._obs

    def _link_pos(self, link: int) -> np.ndarray:
        return np.asarray(self._p.getLinkState(self.robot, link, computeForwardKinematics=self._fk)[0])

    def _body_xy(self) -> np.ndarray:
        """spec 2.4: mean x/y over the original's 17 parts: every link of the robot (at its COM, as
        ``BodyPart.pose``) and the floor (at its base position)."""
        links = self._p.getLinkStates(self.robot, list(range(self.num_links)), computeForwardKinematics=self._fk)
        xy = [ls[0][:2] for ls in links] + [self._p.getBasePositionAndOrientation(self.floor)[0][:2]]
        return np.mean(np.asarray(xy), 0)

    def _calc_potential(self) -> float:
        if self.name != "cheetah":
            return 0.0
        xy = self._body_xy()
        return -float(np.hypot(WALK_TARGET_X - xy[0], xy[1])) / PHYSICS_DT

    def _physics_reward(self, action: np.ndarray) -> tuple[float, float, bool]:
        """Reward of the physics step just taken, its progress term, and alive (cheetah)."""
        if self.name == "pendulum":
            theta = self._p.getJointState(self.robot, self._joint_index["hinge"])[0]
            return float(np.cos(theta)), 0.0, True
        if self.late_progress:  # the potential of the previous step's readout (spec 2.4)
            potential, self._read_potential = self._read_potential, self._calc_potential()
        else:
            potential = self._calc_potential()
        progress = potential - self._potential
        self._potential = potential
        z = self._link_pos(self._track)[2]
        alive = ALIVE_Z[0] < z < ALIVE_Z[1]
        electricity = -0.1 * float(np.mean(np.square(action)))
        return (1.0 if alive else -1.0) + progress + electricity, progress, alive

    def state_obs(self) -> dict[str, np.ndarray]:
        """``ground_truth`` (and the pendulum's ``position``) of the current state, spec 2.6."""
        pb = self._p
        if self.name == "pendulum":
            (x, vx), (th, thd) = [pb.getJointState(self.robot, self._joint_index[n])[:2] for n in ("slider", "hinge")]
            c, s = np.cos(th), np.sin(th)
            return {"ground_truth": np.array([x, vx, c, s, thd], np.float32),
                    "position": np.array([x, c, s], np.float32)}
        ls = pb.getLinkState(self.robot, self._track, computeLinkVelocity=1, computeForwardKinematics=self._fk)
        z = ls[0][2]
        roll, pitch, yaw = _rpy(ls[1])
        rot = np.array([[np.cos(-yaw), -np.sin(-yaw), 0], [np.sin(-yaw), np.cos(-yaw), 0], [0, 0, 1]])
        v = rot @ np.asarray(ls[6])
        st = pb.getJointStates(self.robot, self.act_joints)
        q, qd = np.array([s[0] for s in st]), np.array([s[1] for s in st])
        mid, half = (self._lo + self._hi) / 2, (self._hi - self._lo) / 2
        joints = np.stack([(q - mid) / half, 0.1 * qd], -1).reshape(-1)
        gt = np.concatenate([[z - self._z0], 0.3 * v, [roll, pitch], joints])
        return {"ground_truth": np.clip(gt, -5, 5).astype(np.float32)}

    # ------------------------------------------------------------------------------------------------------ camera
    def camera_target(self) -> tuple[float, float, float]:
        """spec 2.3: (x_cart, 1.5, 1) for the pendulum, (x_torso, y_torso + 1, 1) for the cheetah."""
        pos = self._link_pos(self._track)
        y = self.spec.target_y if self.spec.target_y is not None else pos[1] + 1.0
        return float(pos[0]), float(y), 1.0

    def view_matrix(self) -> list[float]:
        return self._p.computeViewMatrixFromYawPitchRoll(self.camera_target(), CAMERA_DISTANCE, 0, 0, 0, 2)

    def projection_matrix(self) -> list[float]:
        return self._p.computeProjectionMatrixFOV(CAMERA_FOV, 1.0, CAMERA_NEAR, CAMERA_FAR)

    def render_full(self) -> tuple[np.ndarray, np.ndarray]:
        """The full-size TinyRenderer frame uint8[R, R, 3] and the robot mask bool[R, R] (PyBullet's segmentation:
        every object but the floor; the pendulum's rail included, as in our renderer's geom-id image)."""
        r = self.render_size
        _, _, rgb, _, seg = self._p.getCameraImage(r, r, self.view_matrix(), self.projection_matrix(),
                                                   renderer=p.ER_TINY_RENDERER,
                                                   flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX)
        seg = np.asarray(seg, np.int64).reshape(r, r)
        mask = (seg >= 0) & ((seg & ((1 << 24) - 1)) != self.floor)
        return np.asarray(rgb, np.uint8).reshape(r, r, 4)[..., :3].copy(), mask

    def _frame(self) -> np.ndarray:
        if not self.render_enabled:
            return np.zeros((self.image_size, self.image_size, 3), np.uint8)
        r = self.render_size
        _, _, rgb, _, _ = self._p.getCameraImage(r, r, self.view_matrix(), self.projection_matrix(),
                                                 renderer=p.ER_TINY_RENDERER)
        rgb = np.asarray(rgb, np.uint8).reshape(r, r, 4)[..., :3]
        return rgb.copy() if self.image_size == r else _resize(rgb, self.image_size)

    def _make_obs(self, frames: list[np.ndarray]) -> dict[str, np.ndarray]:
        obs = self.state_obs()
        obs["pixels"] = np.concatenate([f.transpose(2, 0, 1) for f in frames], 0)
        obs["time"] = np.array([self._steps], np.float32)
        return obs

    # ------------------------------------------------------------------------------------------------- reset/step
    def init_qpos_qvel(self) -> tuple[np.ndarray, np.ndarray]:
        """spec 2.5: the fixed start (srl) or the original's random start (task), from the env's RNG."""
        qpos = np.zeros(self.nq)
        if self.name == "pendulum":
            qpos[1] = SRL_HINGE
            if self.mode == "task":
                qpos[0] += self.rng.uniform(-0.8, 0.8)
                qpos[1] += self.rng.uniform(-0.3, 0.3)
        elif self.mode == "task":
            qpos[3:] += self.rng.uniform(-0.1, 0.1, 6)
        return qpos, np.zeros(self.nq)

    def reset(self) -> dict[str, np.ndarray]:
        """A new episode from the saved initial state (``restoreState``) and the initial joint state of spec 2.5."""
        self._p.restoreState(self._state0)
        self._steps, self._score, self._return = 0, 0.0, 0.0
        return self.set_state(*self.init_qpos_qvel())

    def check_action(self, action) -> np.ndarray:
        a = np.asarray(action, np.float64)
        if a.shape != (self.action_size,):
            raise ValueError(f"action has shape {a.shape}; expected ({self.action_size},) for env {self.name!r}")
        if not np.all(np.isfinite(a)) or np.any(np.abs(a) > 1.0):
            raise ValueError(f"actions must lie in [-1, 1]; got {a.tolist()}")
        return a

    def physics_step(self, action) -> tuple[float, float, bool]:
        """One physics step of the original (0.0165 s): joint torques, ``stepSimulation``; returns its reward,
        progress and alive."""
        a = np.clip(action, -1.0, 1.0)
        self._p.setJointMotorControlArray(self.robot, self.act_joints, p.TORQUE_CONTROL,
                                          forces=list(self.gains * a))
        self._p.stepSimulation()
        return self._physics_reward(a)

    def step(self, action) -> tuple[dict[str, np.ndarray], float, bool, dict]:
        """One decision: the action for ``action_repeat`` physics steps, frames after the last ``n_stack``."""
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        a = self.check_action(action)
        frames, progress = [], 0.0
        for rep in range(self.action_repeat):
            r, prog, alive = self.physics_step(a)
            progress += prog
            if rep >= self.action_repeat - self.n_stack:
                frames.append(self._frame())
        reward = self.action_repeat * r  # spec 2.4: 4 x the last physics step's reward
        self._steps += 1
        self._return += reward
        self._score += progress if self.name == "cheetah" else reward
        timeout = self._steps >= self.horizon
        fell = self.mode == "task" and self.terminate_on_fall and not alive
        self._obs = self._make_obs(frames)
        info = {"steps": self._steps, "score": self._score, "episode_return": self._return, "progress": progress,
                "truncation": float(timeout and not fell), "alive": bool(alive)}
        return self._obs, float(reward), bool(timeout or fell), info
