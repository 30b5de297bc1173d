"""The original TurtleBot maze (bullet_envs' ``TurtlebotMazeEnv`` as XSRL drives it) on PyBullet.

``MazeEnv(mode, seed, ...)`` rebuilds the maze of spec 1 in a DIRECT PyBullet client of its own:

- scene (spec 1.2): pybullet_data's ``plane.urdf`` (pip pybullet_data: 1 m x 1 m light-blue/white checker) and the
  8 walls of ``WALLS``, fixed boxes of visual size ``L x 0.1 x 1.0`` centred at z = 0 (visible from z = -0.5 to
  0.5), yaw 0 or pi/2, coloured with the original's RGBA; they are created in the original's loading order
  (``LOAD_ORDER``), ``WALLS`` keeps the order of its ``self.walls`` list (index 7, wall_bottomRight, is the
  distractor). They are visual-only static multibodies (no collision shape: nothing is simulated); TinyRenderer
  draws them byte-identically to the original's URDF boxes (checked with equivalent URDF files). The robot is a
  visual-only cylinder of the kobuki's radius (0.176 m): the original's turtlebot.urdf is not in pybullet_data
  (spec 13), the body is teleported, never simulated, and its own camera never sees it;
- kinematics (spec 1.1): no ``stepSimulation``; an action ``a`` in [-1, 1]^2 is a world-frame displacement
  ``a * POS_MULTIPLIER`` (0.253125 m per unit); the heading becomes ``atan2(a1, a0)`` whenever a component is
  non-zero (a zero action keeps it); a move that fails the bump test of spec 1.2 (``collides``) is undone (no
  sliding) but the heading change stays; then the body is teleported;
- camera (spec 1.3): first person, eye ``p + d`` at z 0.13, target ``p + 2 d`` at z 0.12, ``d = POS_MULTIPLIER
  (cos theta, sin theta)``, fov 90, aspect 1, near 0.1, far 100, 96x96 TinyRenderer (what the original's
  DIRECT client renders with, whatever renderer it asks for), RGB of RGBA, ``cv2.INTER_CUBIC`` to 64x64,
  channels first: ``pixels: uint8[3, 64, 64]``. At pybullet 3.2.7 the frames at the fixed start are byte-identical
  to the original's (``shared/spec/reference/fpv_start_*.png``);
- episodes (spec 1.4, 1.7): ``srl`` mode starts at the fixed (5.25, 3.75), ``task`` mode draws a new goal from the
  three zones of ``GOAL_ZONES`` (zone uniform, then x, then y uniform) and a start from the same zones, redrawn
  until >= 3 * TARGET_RADIUS = 0.6 m from the goal; the heading at reset is U[0, 2 pi) in both modes. As the
  original's, the constructor already resets once (spec 1.4): the first episode a user sees is the env RNG's second
  draw (with ``seed=2`` its heading is ``RandomState(2).uniform(0, 2 pi, 2)[1]``). ``done`` is ``steps >= horizon``
  (500 in srl; XSRL staggers 500..531, see ``envs_bullet.vector``; 100 in task); there is no other termination;
- reward: task mode is the GoalWrapper reward the RL code trains on, ``-(|p - goal| > 0.2)`` in {-1, 0}, with
  ``info['is_success'] = reward + 1`` (spec 1.7: no wall penalty, no goal bonus); srl mode is the env's own
  ``-int(has_bumped)``: -1 on a bump (a reverted move), 0 otherwise (spec 1.4; no target exists in srl mode);
- ``state_at(x, y, heading)``: the observation at a chosen pose, with no RNG drawn (parity checks);
- distractor (spec 1.6): with ``distractor=True`` wall_bottomRight gets a random colour ``randint(0, 255, 3) / 255``
  (values 0..254, alpha 1) at the start of every ``step``; reset does not re-colour it;
- ``info['end_reached']``: the original's ``endDetector`` (spec 1.8), ``x > 5.23 and y < 1.04987811``.

Randomness: the original draws the heading from the env's ``np.random.RandomState(seed)`` but the goal/start zones
and the distractor colours from global RNGs (``np.random``, ``random``). Here everything is reproducible per env:
the env RNG ``rng = RandomState(seed)`` draws goal, start and heading (in that order, the original's), and the
distractor colours come from a second ``RandomState`` seeded from ``(seed, 1)`` (``color_rng``), so that they do
not shift the episode draws. ``step(action, distractor_rgb=...)`` and ``set_distractor_color`` set the colour
explicitly (parity runs).

Numbers: the original computes the displacement ``action * posMultiplier`` in the action's float dtype (numpy does
not promote a float32 array times a Python float) and adds it to the float64 position; so does ``step`` (integer
actions are taken as float64). Positions are float64 as in PyBullet; the observations are float32.

Pure-numpy parts (``collides``, ``detect_collision``, ``end_reached``, the constants) need no client; the JAX twin
copies the numbers from the spec.
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pybullet as p
import pybullet_data

from envs_bullet.torque import BulletClient, _quiet_stdout

MODES = ("srl", "task")
HORIZONS = {"srl": 500, "task": 100}  # spec 1.4 (XSRL maxStep 500) and 1.7 (RL episodes of 100 steps)

# ------------------------------------------------------------------------------------------ geometry (spec 1.2)
UNIT = 1.50
MAZE_X, MAZE_Y = UNIT * 4, UNIT * 3  # outer rectangle [0, 6] x [0, 4.5]
ROBOT_DIAMETER = 0.4
COLLISION_MARGIN = 0.25
WALL_LIMIT = COLLISION_MARGIN + ROBOT_DIAMETER / 2  # 0.45: the margin of the bump test, on the robot centre
POS_MULTIPLIER = 4 * (UNIT * 3 - WALL_LIMIT) / 64  # 0.253125 m per unit action per axis (spec 1.1)
ROBOT_RADIUS = 0.176  # kobuki base (spec 1.1); the body is never seen by its own camera
ROBOT_HEIGHT = 0.4
START_XY = (UNIT * 3 + UNIT / 2, UNIT * 2 + UNIT / 2)  # (5.25, 3.75), spec 1.4
TARGET_RADIUS = 0.20  # spec 1.7
START_MIN_GOAL_DISTANCE = 3 * TARGET_RADIUS  # task-mode starts are redrawn until this far from the goal
END_X, END_Y = 5.23, 1.04987811  # endDetector (spec 1.8): x > END_X and y < END_Y

# the bump test's thresholds, computed as the original computes them (bit-identical floats)
_INNER_X = UNIT - WALL_LIMIT  # 1.05: the inner block x > 1.05 ...
_INNER_Y_LO, _INNER_Y_HI = UNIT - WALL_LIMIT, 2 * UNIT + WALL_LIMIT  # ... and 1.05 < y < 3.45
_MAX_X, _MAX_Y = MAZE_X - WALL_LIMIT, MAZE_Y - WALL_LIMIT  # 5.55, 4.05

# the positions the robot centre may occupy: the union of these closed boxes (x_lo, x_hi, y_lo, y_hi)
FREE_REGION = (
    (WALL_LIMIT, _MAX_X, WALL_LIMIT, _INNER_Y_LO),  # bottom corridor y in [0.45, 1.05] (the far end)
    (WALL_LIMIT, _MAX_X, _INNER_Y_HI, _MAX_Y),  # top corridor y in [3.45, 4.05] (the start)
    (WALL_LIMIT, _INNER_X, WALL_LIMIT, _MAX_Y),  # connector x in [0.45, 1.05]
)
FREE_REGION_TEXT = ("the U-shaped free region: x in [0.45, 5.55] with y in [0.45, 1.05] (bottom corridor) or "
                    "y in [3.45, 4.05] (top corridor), or x in [0.45, 1.05] with y in [0.45, 4.05] (connector)")

# goal / random-start zones of init_goal (spec 1.7): zone uniform in {1, 2, 3}, then x, then y uniform
GOAL_ZONES = {
    1: ((WALL_LIMIT, MAZE_X - WALL_LIMIT), (WALL_LIMIT, UNIT - WALL_LIMIT)),  # bottom corridor
    2: ((WALL_LIMIT, MAZE_X - WALL_LIMIT), (UNIT * 2 + WALL_LIMIT, UNIT * 3 - WALL_LIMIT)),  # top corridor
    3: ((WALL_LIMIT, UNIT - WALL_LIMIT), (UNIT + WALL_LIMIT, 2 * UNIT - WALL_LIMIT)),  # connector, y in [1.95, 2.55]
}

# colours (RGBA / 255, spec 1.2)
YELLOW = (252, 207, 3, 255)
GREEN = (3, 252, 34, 255)
BLUE = (3, 136, 252, 255)
PURPLE = (157, 3, 252, 255)
ROBOT_RGBA = (0.85, 0.85, 0.85, 1.0)


@dataclasses.dataclass(frozen=True)
class Wall:
    name: str
    length: float  # visual box length x 0.1 x 1.0 (wallMaze1 6, wallMaze2 4.5, wallMaze3 1.5)
    center: tuple[float, float]
    yaw: float
    rgba255: tuple[int, int, int, int]

    @property
    def rgba(self) -> list[float]:
        return [c / 255.0 for c in self.rgba255]


# in the order of the original's ``self.walls`` list (spec 1.2 table)
WALLS = (
    Wall("wall_left", UNIT * 4, (UNIT * 4 / 2, 0.0), 0.0, YELLOW),
    Wall("wall_bottom", UNIT, (UNIT, UNIT * 3 / 2), math.pi / 2, BLUE),
    Wall("wall_right", UNIT * 4, (UNIT * 4 / 2, UNIT * 3), 0.0, GREEN),
    Wall("wall_top", UNIT * 3, (0.0, UNIT * 3 / 2), math.pi / 2, PURPLE),
    Wall("wall_inLeft", UNIT * 3, (UNIT + UNIT * 3 / 2, UNIT), 0.0, BLUE),
    Wall("wall_inRight", UNIT * 3, (UNIT + UNIT * 3 / 2, 2 * UNIT), 0.0, BLUE),
    Wall("wall_bottomLeft", UNIT, (UNIT * 4, UNIT / 2), math.pi / 2, GREEN),
    Wall("wall_bottomRight", UNIT, (UNIT * 4, UNIT * 2 + UNIT / 2), math.pi / 2, YELLOW),
)
LOAD_ORDER = (0, 2, 3, 4, 5, 1, 6, 7)  # createWalls loads left, right, top, inLeft, inRight, bottom, bottomLeft, ...
DISTRACTOR_WALL = 7  # wall_bottomRight (spec 1.6)
WALL_HEIGHT, WALL_THICKNESS = 1.0, 0.1

# cameras (spec 1.3)
FPV_EYE_Z, FPV_TARGET_Z = 0.13, 0.12
FPV_FOV, CAMERA_NEAR, CAMERA_FAR = 90.0, 0.1, 100.0
MAP_TARGET, MAP_DISTANCE, MAP_YAW, MAP_PITCH, MAP_FOV = (MAZE_X / 2, MAZE_Y / 2, 0.0), MAZE_X, 180.0, -90.0, 60.0

_OPTIONS = ("mode", "seed", "horizon", "distractor", "render", "render_size", "image_size")


# ------------------------------------------------------------------------------------------------ pure numpy parts
def collides(x, y):
    """The original's ``detect_collision`` on the robot centre (spec 1.2), elementwise on numbers or arrays:
    True iff ``(x > 1.05 and 1.05 < y < 3.45) or x < 0.45 or x > 5.55 or y < 0.45 or y > 4.05``."""
    x, y = np.asarray(x), np.asarray(y)
    inner = (x > _INNER_X) & (y < _INNER_Y_HI) & (y > _INNER_Y_LO)
    out = inner | (x < WALL_LIMIT) | (x > _MAX_X) | (y < WALL_LIMIT) | (y > _MAX_Y)
    return bool(out) if out.ndim == 0 else out


def detect_collision(xy):
    """``collides`` on ``xy[..., 0], xy[..., 1]`` (a position or a batch of positions; extra entries such as z
    are ignored)."""
    xy = np.asarray(xy)
    return collides(xy[..., 0], xy[..., 1])


def end_reached(x, y):
    """The original's ``endDetector`` (spec 1.8): the far end of the bottom corridor, elementwise."""
    out = (np.asarray(x) > END_X) & (np.asarray(y) < END_Y)
    return bool(out) if out.ndim == 0 else out


def displacement(action) -> np.ndarray:
    """``action * POS_MULTIPLIER`` as the original computes it: in the action's float dtype (float64 for ints)."""
    a = np.asarray(action)
    if not np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float64)
    return a * POS_MULTIPLIER  # a float32 array times a Python float stays float32 (NEP 50 and numpy 1.x alike)


def check_action(action) -> np.ndarray:
    """The action as an array of shape (2,) with |a_i| <= 1 (the original's asserts), else ValueError."""
    try:
        a = np.asarray(action)
        if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
            raise TypeError
    except (TypeError, ValueError):
        raise ValueError(f"action must be a real array of shape (2,); got {action!r}") from None
    if a.shape != (2,):
        raise ValueError(f"action has shape {a.shape}; expected (2,) (a world-frame (dx, dy) in [-1, 1]^2)")
    if not np.all(np.isfinite(a)) or np.any(np.abs(a) > 1):
        raise ValueError(f"action components must lie in [-1, 1]; got {a.tolist()}")
    return a


def sample_zone_point(rng: np.random.RandomState) -> np.ndarray:
    """``init_goal`` (spec 1.7): zone uniform in {1, 2, 3}, then x, then y uniform in the zone; float64[2]."""
    zone = int(rng.randint(1, 4))
    (x_lo, x_hi), (y_lo, y_hi) = GOAL_ZONES[zone]
    x = rng.uniform(x_lo, x_hi)
    y = rng.uniform(y_lo, y_hi)
    return np.array([x, y], np.float64)


def camera_eye_target(x: float, y: float, theta: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Eye and target of the first-person camera (spec 1.3), computed as the original: ``future = p + POS_MULTIPLIER
    (cos, sin)``, ``d = future - p``, eye ``p + d`` at z 0.13, target ``future + d`` at z 0.12."""
    pos = np.array([x, y], np.float64)
    future = pos + np.array([np.cos(theta), np.sin(theta)]) * POS_MULTIPLIER
    d = future - pos
    return (pos[0] + d[0], pos[1] + d[1], FPV_EYE_Z), (future[0] + d[0], future[1] + d[1], FPV_TARGET_Z)


def _resize(img: np.ndarray, size: int) -> np.ndarray:
    import cv2  # the original's resize (spec 1.3); opencv-python-headless

    return cv2.resize(img, (size, size), interpolation=cv2.INTER_CUBIC)


def _check_xy(value, what: str) -> np.ndarray:
    try:
        xy = np.asarray(value, np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be an (x, y) pair of numbers; got {value!r}") from None
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        raise ValueError(f"{what} must be a finite (x, y) pair; got {value!r}")
    return xy


def _check_heading(value) -> float:
    try:
        heading = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"heading must be a number (radians); got {value!r}") from None
    if not math.isfinite(heading):
        raise ValueError(f"heading must be finite; got {value!r}")
    return heading


# ----------------------------------------------------------------------------------------------------------- env
class MazeEnv:
    """The original TurtleBot maze on PyBullet (numpy in and out). See the module docstring.

    Args (keyword, validated; an unknown option raises ValueError):
      mode: 'srl' (fixed start, horizon 500) or 'task' (goal task of spec 1.7, random start, horizon 100).
      seed: int >= 0, seed of the env RNG (``np.random.RandomState``: goal, start, heading) and, through
        ``(seed, 1)``, of the distractor colour RNG.
      horizon: episode length in steps (default 500 in srl, 100 in task).
      distractor: re-colour wall_bottomRight at the start of every step (spec 1.6).
      render: False skips the frames (``pixels`` are zeros): kinematics-only runs.
      render_size: the camera's resolution (96, the original's state_w/state_h).
      image_size: the observation's resolution (64; cubic resize when it differs from render_size).
    """

    def __init__(self, mode: str = "srl", seed: int = 0, horizon: int | None = None, distractor: bool = False,
                 render: bool = True, render_size: int = 96, image_size: int = 64, **unknown):
        if unknown:
            raise ValueError(f"unknown MazeEnv option(s) {sorted(unknown)}; valid options: {list(_OPTIONS)}")
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; valid modes: {list(MODES)}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
            raise ValueError(f"seed must be an int in [0, 2**32); got {seed!r}")
        if horizon is None:
            horizon = HORIZONS[mode]
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise ValueError(f"horizon must be a positive int; got {horizon!r}")
        if not isinstance(distractor, (bool, np.bool_)):
            raise ValueError(f"distractor must be True or False; got {distractor!r}")
        if not isinstance(render, (bool, np.bool_)):
            raise ValueError(f"render must be True or False; got {render!r}")
        for name, v in (("render_size", render_size), ("image_size", image_size)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 8 <= v <= 1024:
                raise ValueError(f"{name} must be an int in [8, 1024]; got {v!r}")
        self.mode, self.seed, self.horizon = mode, int(seed), int(horizon)
        self.distractor, self.render_enabled = bool(distractor), bool(render)
        self.render_size, self.image_size = int(render_size), int(image_size)
        self.rng = np.random.RandomState(self.seed)
        self.color_rng = np.random.RandomState(np.random.SeedSequence((self.seed, 1)).generate_state(4))
        with _quiet_stdout():
            self._p = BulletClient()
            self._build()
        self._pos = np.array([START_XY[0], START_XY[1], 0.0])
        self.theta = 0.0
        self.goal: np.ndarray | None = None
        self._steps = 0
        self._obs = None
        self.distractor_rgb: np.ndarray | None = None  # the distractor wall's last colour (0..255), None = yellow
        self._proj = self._p.computeProjectionMatrixFOV(FPV_FOV, 1.0, CAMERA_NEAR, CAMERA_FAR)
        self.reset()  # the original's constructor resets once (spec 1.4): the user's first reset is the 2nd draw

    # ------------------------------------------------------------------------------------------------------ set-up
    def _build(self) -> None:
        pb = self._p
        self.floor_id = pb.loadURDF(os.path.join(pybullet_data.getDataPath(), "plane.urdf"))
        ids = [None] * len(WALLS)
        for i in LOAD_ORDER:
            w = WALLS[i]
            vis = pb.createVisualShape(p.GEOM_BOX, halfExtents=[w.length / 2, WALL_THICKNESS / 2, WALL_HEIGHT / 2],
                                       rgbaColor=w.rgba)
            ids[i] = pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vis,
                                        basePosition=[w.center[0], w.center[1], 0.0],
                                        baseOrientation=p.getQuaternionFromEuler([0, 0, w.yaw]))
            pb.changeVisualShape(ids[i], -1, rgbaColor=w.rgba)
        self.wall_ids = tuple(ids)  # in WALLS order
        vis = pb.createVisualShape(p.GEOM_CYLINDER, radius=ROBOT_RADIUS, length=ROBOT_HEIGHT, rgbaColor=ROBOT_RGBA,
                                   visualFramePosition=[0, 0, ROBOT_HEIGHT / 2])
        self.robot_id = pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vis,
                                           basePosition=[START_XY[0], START_XY[1], 0.0])

    def close(self) -> None:
        if getattr(self, "_p", None) is not None:
            self._p.disconnect()
            self._p = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001  (at interpreter shutdown pybullet may be gone)
            pass

    @property
    def client(self) -> BulletClient:
        return self._p

    @property
    def steps(self) -> int:
        return self._steps

    @property
    def position(self) -> np.ndarray:
        """The robot centre (x, y), float64 (the value the bump test sees)."""
        return self._pos[:2].copy()

    # ------------------------------------------------------------------------------------------------- distractor
    def set_distractor_color(self, rgb) -> None:
        """Colours wall_bottomRight ``rgb / 255`` (three ints in [0, 255], alpha 1), as the distractor does."""
        c = np.asarray(rgb)
        if c.shape != (3,) or not np.all(np.isfinite(c)) or np.any(c < 0) or np.any(c > 255):
            raise ValueError(f"distractor colour must be 3 values in [0, 255]; got {rgb!r}")
        self._p.changeVisualShape(self.wall_ids[DISTRACTOR_WALL], -1,
                                  rgbaColor=[float(v) / 255.0 for v in c] + [1.0])
        self.distractor_rgb = c

    # ------------------------------------------------------------------------------------------------------ camera
    def view_matrix(self) -> list[float]:
        x, y = self._read_pose()[:2]
        eye, target = camera_eye_target(x, y, self.theta)
        return self._p.computeViewMatrix(eye, target, [0, 0, 1])

    def projection_matrix(self) -> list[float]:
        return self._proj

    def _camera(self, size: int, view, proj, flags: int = 0):
        _, _, rgb, _, seg = self._p.getCameraImage(size, size, view, proj, renderer=p.ER_TINY_RENDERER, flags=flags)
        return np.asarray(rgb, np.uint8).reshape(size, size, 4)[..., :3].copy(), seg

    def render_full(self) -> tuple[np.ndarray, np.ndarray]:
        """The first-person TinyRenderer frame at full size, uint8[R, R, 3], and PyBullet's segmentation mask
        int32[R, R] (the body unique id of each pixel, -1 for the sky; ``wall_mask`` keeps the walls)."""
        r = self.render_size
        rgb, seg = self._camera(r, self.view_matrix(), self._proj)
        return rgb, np.asarray(seg, np.int32).reshape(r, r)

    def wall_mask(self, seg) -> np.ndarray:
        """bool[...]: pixels of ``seg`` (from ``render_full``) that show a wall."""
        return np.isin(np.asarray(seg), self.wall_ids)

    def map_view(self, size: int = 256) -> np.ndarray:
        """The original's map camera (``camera_id=1``, spec 1.3: from above, yaw 180, fov 60) at size x size,
        uint8[size, size, 3], for visual checks (the robot shows as a grey disc)."""
        view = self._p.computeViewMatrixFromYawPitchRoll(MAP_TARGET, MAP_DISTANCE, MAP_YAW, MAP_PITCH, 0, 2)
        proj = self._p.computeProjectionMatrixFOV(MAP_FOV, 1.0, CAMERA_NEAR, CAMERA_FAR)
        return self._camera(int(size), view, proj)[0]

    def frame(self) -> np.ndarray:
        """The observation frame uint8[image_size, image_size, 3] (HWC): 96x96 render, cubic resize."""
        if not self.render_enabled:
            return np.zeros((self.image_size, self.image_size, 3), np.uint8)
        r = self.render_size
        rgb, _ = self._camera(r, self.view_matrix(), self._proj, flags=p.ER_NO_SEGMENTATION_MASK)
        return rgb if self.image_size == r else _resize(rgb, self.image_size)

    # ------------------------------------------------------------------------------------------------- reset/step
    def _read_pose(self) -> np.ndarray:
        """[x, y, yaw mod 2 pi] of the body as PyBullet returns it (the original's getExtendedObservation)."""
        pos, orn = self._p.getBasePositionAndOrientation(self.robot_id)
        yaw = p.getEulerFromQuaternion(orn)[2] % (2 * np.pi)
        return np.array([pos[0], pos[1], yaw], np.float64)

    def _teleport(self) -> None:
        self._p.resetBasePositionAndOrientation(self.robot_id, self._pos.tolist(),
                                                p.getQuaternionFromEuler([0, 0, self.theta]))

    def _make_obs(self) -> dict[str, np.ndarray]:
        obs = {"pixels": self.frame().transpose(2, 0, 1).copy(),
               "ground_truth": self._read_pose().astype(np.float32)}
        if self.mode == "task":
            obs["goal"] = self.goal.astype(np.float32)
        obs["time"] = np.array([self._steps], np.float32)
        return obs

    def reset(self, pos=None, heading=None, goal=None) -> dict[str, np.ndarray]:
        """A new episode (spec 1.4, 1.7). Task mode draws a new goal (unless ``goal``), then a start (unless
        ``pos``) redrawn until >= 0.6 m from the goal; srl mode starts at (5.25, 3.75). The heading is
        U[0, 2 pi) from the env RNG unless ``heading`` is given. A ``pos`` or ``goal`` outside the free region
        raises ValueError."""
        if pos is not None:
            pos = _check_xy(pos, "pos")
            if collides(*pos):
                raise ValueError(f"start position {tuple(pos.tolist())} fails the bump test; it must lie in "
                                 f"{FREE_REGION_TEXT}")
        if heading is not None:
            heading = _check_heading(heading)
        if goal is not None:
            if self.mode != "task":
                raise ValueError("goal is a task-mode option; this env has mode 'srl'")
            goal = _check_xy(goal, "goal")
            if collides(*goal):
                raise ValueError(f"goal {tuple(goal.tolist())} fails the bump test; it must lie in "
                                 f"{FREE_REGION_TEXT}")
        if self.mode == "task":
            self.goal = goal if goal is not None else sample_zone_point(self.rng)
            if pos is None:
                while True:
                    pos = sample_zone_point(self.rng)
                    if np.linalg.norm(pos - self.goal) >= START_MIN_GOAL_DISTANCE:
                        break
        elif pos is None:
            pos = np.array(START_XY, np.float64)
        self.theta = heading if heading is not None else self.rng.uniform(low=0, high=2 * np.pi)
        self._pos = np.array([pos[0], pos[1], 0.0])
        self._teleport()
        self._steps = 0
        self._obs = self._make_obs()
        return self._obs

    def state_at(self, x, y, heading, goal=None) -> dict[str, np.ndarray]:
        """Step 0 of an episode with the robot at (x, y) facing ``heading`` (radians), and its observation: ``reset``
        with everything given, so no RNG is drawn; ``goal`` (task mode) defaults to the current goal."""
        goal = self.goal if goal is None and self.mode == "task" else goal
        return self.reset(pos=(x, y), heading=_check_heading(heading), goal=goal)

    def get_state(self) -> dict:
        """Everything that decides the future of this env (pose, counters, goal, both RNGs, the distractor's
        colour) as plain Python values, for checkpoints: ``set_state`` on a fresh env continues identically."""
        def rng_state(r):
            name, keys, pos, has_gauss, gauss = r.get_state()
            return [name, keys.tolist(), int(pos), int(has_gauss), float(gauss)]

        return {"pos": self._pos.tolist(), "theta": float(self.theta), "steps": int(self._steps),
                "horizon": int(self.horizon), "goal": None if self.goal is None else np.asarray(self.goal).tolist(),
                "rng": rng_state(self.rng), "color_rng": rng_state(self.color_rng),
                "distractor_rgb": None if self.distractor_rgb is None else np.asarray(self.distractor_rgb).tolist()}

    def set_state(self, state: dict) -> dict[str, np.ndarray]:
        """Restores ``get_state()``'s output; returns the observation at that state."""
        missing = sorted({"pos", "theta", "steps", "horizon", "goal", "rng", "color_rng", "distractor_rgb"}
                         - set(state))
        if missing:
            raise ValueError(f"maze env state lacks {missing}")
        self._pos = np.asarray(state["pos"], np.float64)
        self.theta = float(state["theta"])
        self._steps = int(state["steps"])
        self.horizon = int(state["horizon"])
        self.goal = None if state["goal"] is None else np.asarray(state["goal"], np.float64)
        for attr in ("rng", "color_rng"):
            name, keys, pos, has_gauss, gauss = state[attr]
            getattr(self, attr).set_state((name, np.asarray(keys, np.uint32), pos, has_gauss, gauss))
        if state["distractor_rgb"] is not None:
            self.set_distractor_color(state["distractor_rgb"])
        self._teleport()
        self._obs = self._make_obs()
        return self._obs

    detect_collision = staticmethod(detect_collision)  # the original's method name (spec 1.2)

    def bump(self, action) -> bool:
        """The original's ``bump_detection``: would ``action`` move the robot into a wall? (Nothing moves.)"""
        a = check_action(action)
        return collides(*(self._pos[:2] + displacement(a)))

    def step(self, action, distractor_rgb=None) -> tuple[dict[str, np.ndarray], float, bool, dict]:
        """One step of spec 1.1 (see the module docstring); ``distractor_rgb`` (three ints in [0, 255]) replaces
        the distractor's random colour for this step (distractor envs only; the colour RNG is then not drawn)."""
        if distractor_rgb is not None and not self.distractor:
            raise ValueError("distractor_rgb given but this env has distractor=False (use set_distractor_color)")
        if self.distractor:  # spec 1.6: at the start of every step, before the action check
            self.set_distractor_color(self.color_rng.randint(0, 255, 3) if distractor_rgb is None else distractor_rgb)
        a = check_action(action)
        if np.any(a != 0):
            self.theta = float(np.arctan2(a[1], a[0]))
        previous = self._pos.copy()
        self._pos[:2] += displacement(a)
        bumped = collides(self._pos[0], self._pos[1])
        if bumped:
            self._pos = previous
        self._teleport()
        self._steps += 1
        self._obs = obs = self._make_obs()
        info = {"bumped": bool(bumped), "end_reached": end_reached(self._pos[0], self._pos[1]),
                "steps": self._steps}
        if self.mode == "task":
            reward = -float(np.linalg.norm(self._pos[:2] - self.goal) > TARGET_RADIUS)  # GoalWrapper (spec 1.7)
            info["is_success"] = reward + 1.0
        else:
            reward = -float(bumped)  # the env's own reward with no target: -int(has_bumped) (spec 1.4)
        return obs, reward, self._steps >= self.horizon, info
