"""The TurtleBot maze of XSRL as a pure JAX env (spec 1): kinematic robot, first-person camera, no physics.

The original never simulates the robot (spec 1.1): an action ``a`` in [-1, 1]^2 is a world-frame displacement
``a * POS_MULTIPLIER``; the heading becomes ``atan2(a_1, a_0)`` whenever ``a != 0``; a move whose end point fails the
geometric bump test (spec 1.2) is reverted (the heading change is kept). The camera sits ``POS_MULTIPLIER`` ahead of
the robot along the heading at z = 0.13 and looks 2.26 degrees down (spec 1.3); frames are rendered at 96x96 by
``envs_mjx.render`` from ``assets/maze.xml`` and resized to 64x64 as ``cv2.INTER_CUBIC`` does.

Same contract as pendulum and cheetah (``envs_mjx.base.PixelEnv``): ``reset(key)``, ``step(state, action)`` with
automatic reset, ``obs = {pixels: uint8[3, 64, 64], ground_truth: [x, y, theta mod 2 pi], time, goal (task)}``,
``info['last_obs']``, staggered horizons through ``VecEnv``. One decision = one move (the maze has no action
repeat and no frame stack). Reward: task mode the GoalWrapper's ``-(|p - goal| > 0.2)`` (spec 1.7), srl mode the
env's own ``-int(has_bumped)``, -1 on a reverted move (spec 1.4), as the PyBullet twin. ``state_at(x, y, heading)``
builds a fresh state at a chosen pose with its observation. Extra info: ``bumped`` (the move was reverted),
``end_reached`` (spec 1.8), and ``score`` = success (within 0.2 m of the goal at some step, task mode).
:meth:`Maze.bump` tests actions without moving, for the rejection sampling of XSRL (spec 3.1); ``Maze.offers``
declares it with the exploration map, the score, the expert test trajectory and the random starts of RAE-explor.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import State
from flax import struct

from envs_mjx import render as rnd
from envs_mjx.base import (EnvConfig, EnvInfo, EpisodeCounters, Exploration, Offers, PixelEnv, RandomStarts, Score,
                           ScriptedTestset, asset_path, resize_planes)

UNIT = 1.50
WALL_LIMIT = 0.45  # collision margin 0.25 + robot diameter / 2 (spec 1.2)
POS_MULTIPLIER = 4 * (UNIT * 3 - WALL_LIMIT) / 64  # 0.253125 m per unit action per axis (spec 1.1)
FIXED_START = (5.25, 3.75)  # spec 1.4
END_X, END_Y = 5.23, 1.04987811  # spec 1.8: endDetector
TARGET_RADIUS = 0.20  # spec 1.7
START_GOAL_MIN_DIST = 3 * TARGET_RADIUS
# spec 1.7: init_goal zones (x range, y range), drawn uniformly over zones
ZONES = np.array([[[0.45, 5.55], [0.45, 1.05]],
                  [[0.45, 5.55], [3.45, 4.05]],
                  [[0.45, 1.05], [1.95, 2.55]]], np.float32)
EYE_Z, TARGET_Z = 0.13, 0.12
DISTRACTOR_WALL = "wall_bottomRight"  # spec 1.6: walls[-1]
WALLS = ("wall_left", "wall_bottom", "wall_right", "wall_top", "wall_inLeft", "wall_inRight", "wall_bottomLeft",
         "wall_bottomRight")
FREE_REGION = ("x in [0.45, 5.55] and y in [0.45, 1.05] (bottom corridor)",
               "x in [0.45, 5.55] and y in [3.45, 4.05] (top corridor)",
               "x in [0.45, 1.05] and y in [0.45, 4.05] (connector)")

# TinyRenderer's default light as it shows in the original maze frames (shared/spec/reference/fpv_start_*.png):
# the floor at 0.937 of its albedo, walls facing -x at 0.75, +y at 0.69, -y at 0.60 (ambient only).
MAZE_LIGHTING = rnd.Lighting(direction=(-0.396, 0.237, 0.888), ambient=0.6, diffuse=0.38)


def collides(x, y):
    """spec 1.2 ``detect_collision`` on the robot centre (numpy or jax, any shape)."""
    m = WALL_LIMIT
    return (((x > UNIT - m) & (y > UNIT - m) & (y < 2 * UNIT + m)) | (x < m) | (x > 4 * UNIT - m) | (y < m)
            | (y > 3 * UNIT - m))


def end_reached(x, y):
    """spec 1.8 ``endDetector``: the far end of the bottom corridor."""
    return (x > END_X) & (y < END_Y)


@dataclasses.dataclass(frozen=True)
class MazeConfig(EnvConfig):
    """Maze options. ``start``: 'fixed' (``start_pos``, the original's XSRL/RAE start), 'random' (zone sampling,
    spec 1.7: RL and RAE-explor), 'auto' (fixed in srl mode, random in task mode). ``heading``: a fixed initial
    heading in radians (the original's ``debug=True`` uses 25 degrees); None: U[0, 2 pi) at every reset."""

    action_repeat: int = 1
    n_stack: int = 1
    fovy: float = 90.0  # spec 1.3
    srl_horizon: int = 500
    task_horizon: int = 100  # spec 1.7: RL episodes of 100 steps
    distractor: bool = False  # spec 1.6: re-colour wall_bottomRight at random at every step
    start: str = "auto"
    start_pos: tuple[float, float] = FIXED_START
    heading: float | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.action_repeat != 1 or self.n_stack != 1:
            raise ValueError(f"the maze moves once per decision and shows one frame: action_repeat and n_stack "
                             f"must be 1, got {self.action_repeat} and {self.n_stack}")
        if self.start not in ("auto", "fixed", "random"):
            raise ValueError(f"unknown start {self.start!r}; valid: ['auto', 'fixed', 'random']")
        x, y = (float(v) for v in self.start_pos)
        if bool(collides(np.float32(x), np.float32(y))):
            raise ValueError(f"start_pos {(x, y)} is inside a wall (bump test of spec 1.2); the robot centre must "
                             f"lie in: {'; '.join(FREE_REGION)}")

    @property
    def random_start(self) -> bool:
        return self.start == "random" or (self.start == "auto" and self.mode == "task")


class MazeInfo(EnvInfo):
    """The maze's ``state.info``: the env's counters and two of its own."""

    bumped: jax.Array  # float32: 1 when this step's move was reverted (spec 1.2)
    end_reached: jax.Array  # float32: 1 when the robot is past the end line (spec 1.8)


@struct.dataclass
class MazeState:
    """The whole state of one maze agent (the ``pipeline_state``)."""

    pos: jax.Array  # float32[2] robot centre x, y
    theta: jax.Array  # float32[] heading (atan2 of the last non-zero action)
    goal: jax.Array  # float32[2] target (task mode; the start in srl mode, unused)
    wall_rgb: jax.Array  # float32[3] colour of the distractor wall


def sample_zones(key: jax.Array, n: int) -> jax.Array:
    """n points drawn as init_goal does (spec 1.7): a zone uniformly, then uniformly inside it. float32[n, 2]."""
    kz, kx = jax.random.split(key)
    zone = jax.random.randint(kz, (n,), 0, len(ZONES))
    lo, hi = jnp.asarray(ZONES[:, :, 0])[zone], jnp.asarray(ZONES[:, :, 1])[zone]
    return lo + (hi - lo) * jax.random.uniform(kx, (n, 2))


class Maze(PixelEnv):
    """The TurtleBot maze: 2-d holonomic moves, 3-channel first-person frames, no physics."""

    xml = "maze.xml"
    config_cls = MazeConfig
    episode_end_keys = PixelEnv.episode_end_keys + ("bumped", "end_reached")
    unsupported_options = ("substeps", "solver_iterations", "ls_iterations", "terminate_on_fall")  # no physics

    def __init__(self, config: MazeConfig):  # noqa: D107  (no physics: PixelEnv.__init__ is not used)
        self.config = config
        mj = mujoco.MjModel.from_xml_path(asset_path(self.xml))
        self.mj_model = mj
        data = mujoco.MjData(mj)
        mujoco.mj_forward(mj, data)
        self.scene = rnd.make_scene(mj, lighting=MAZE_LIGHTING)
        self._geom_xpos = np.asarray(data.geom_xpos, np.float32)
        self._geom_xmat = np.asarray(data.geom_xmat, np.float32).reshape(-1, 3, 3)
        self._rays = rnd.camera_rays(config.render_size, config.render_size, config.fovy)
        gid = {mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_GEOM, g): g for g in range(mj.ngeom)}
        self.wall_geom_ids = np.asarray([gid[w] for w in WALLS], np.int32)
        self._distractor_slot = int(np.flatnonzero(self.scene.geom_ids == gid[DISTRACTOR_WALL])[0])
        self._wall_rgb0 = np.asarray(self.scene.rgb[self._distractor_slot], np.float32)

    # --------------------------------------------------------------------------------------------------- properties
    @property
    def action_size(self) -> int:
        return 2

    @property
    def observation_size(self) -> dict[str, tuple[int, ...]]:
        c = self.config
        sizes = {"pixels": (3, c.image_size, c.image_size), "ground_truth": (3,), "time": (1,)}
        if c.mode == "task":
            sizes["goal"] = (2,)
        return sizes

    @property
    def backend(self) -> str:
        return "jax"

    @property
    def dt(self) -> float:
        return 1.0

    @property
    def fixed_start(self) -> bool:
        return False  # the heading is random at every reset: every reset frame differs

    # ------------------------------------------------------------------------------------------------------ pixels
    def camera(self, ps: MazeState) -> tuple[jax.Array, jax.Array]:
        """spec 1.3: eye = robot + d at z 0.13, target = robot + 2 d at z 0.12, d = POS_MULTIPLIER (cos, sin),
        up = +z (gluLookAt). Returns the position and the frame (columns x right, y up, z back)."""
        d = POS_MULTIPLIER * jnp.stack([jnp.cos(ps.theta), jnp.sin(ps.theta)])
        eye = jnp.concatenate([ps.pos + d, jnp.array([EYE_Z])])
        target = jnp.concatenate([ps.pos + 2 * d, jnp.array([TARGET_Z])])
        f = (target - eye) / jnp.linalg.norm(target - eye)
        right = jnp.cross(f, jnp.array([0.0, 0.0, 1.0]))
        right = right / jnp.linalg.norm(right)
        up = jnp.cross(right, f)
        return eye, jnp.stack([right, up, -f], axis=1)

    def geom_rgb(self, ps: MazeState) -> jax.Array:
        return jnp.asarray(self.scene.rgb).at[self._distractor_slot].set(ps.wall_rgb)

    def render_full(self, ps: MazeState, channels_first: bool = False) -> tuple[jax.Array, jax.Array]:
        """Full-size first-person frame uint8[96, 96, 3] (or [3, 96, 96]) and the geom-id image int32[96, 96]."""
        pos, mat = self.camera(ps)
        return rnd.render(self.scene, self._rays, self._geom_xpos, self._geom_xmat, pos, mat,
                          channels_first=channels_first, rgb=self.geom_rgb(ps))

    def render(self, ps: MazeState) -> jax.Array:
        """Observation frame uint8[3, 64, 64]: 96x96 render, cubic resize (spec 1.3)."""
        size = self.config.image_size
        if not self.config.pixels:
            return jnp.zeros((3, size, size), jnp.uint8)
        return resize_planes(self.render_full(ps, channels_first=True)[0], size)

    # ------------------------------------------------------------------------------------------------------ states
    def init_maze_state(self, key: jax.Array, wall_rgb: jax.Array | None = None) -> MazeState:
        """Start (fixed or zone-sampled at >= 0.6 m from the goal), goal (task mode), heading U[0, 2 pi)."""
        cfg = self.config
        k_goal, k_start, k_head = jax.random.split(key, 3)
        goal = sample_zones(k_goal, 1)[0]
        if cfg.random_start:
            cand = sample_zones(k_start, 32)  # the original re-draws until far enough: the first good one of 32
            ok = jnp.linalg.norm(cand - goal, axis=-1) >= START_GOAL_MIN_DIST
            pos = cand[jnp.argmax(ok)]
        else:
            pos = jnp.asarray(cfg.start_pos, jnp.float32)
        if cfg.heading is None:
            theta = jax.random.uniform(k_head, (), minval=0.0, maxval=2 * math.pi)
        else:
            theta = jnp.float32(cfg.heading)
        rgb = jnp.asarray(self._wall_rgb0) if wall_rgb is None else wall_rgb
        return MazeState(pos=pos, theta=theta, goal=goal, wall_rgb=rgb)

    def maze_obs(self, ps: MazeState, pixels: jax.Array, steps: jax.Array) -> dict[str, jax.Array]:
        obs = {"pixels": pixels,
               "ground_truth": jnp.concatenate([ps.pos, jnp.mod(ps.theta, 2 * math.pi)[None]]),
               "time": steps.astype(jnp.float32)[None]}
        if self.config.mode == "task":
            obs["goal"] = ps.goal
        return obs

    def state_at(self, x, y, heading, goal=None, wall_rgb=None, key: jax.Array | None = None,
                 horizon=None) -> State:
        """A fresh episode's state with the robot at (x, y) facing ``heading`` (radians), and its observation.
        ``goal``: the task-mode goal (default (0, 0)); ``wall_rgb``: the distractor wall's colour in [0, 1] (default
        its own); ``key``: the state's PRNG key for later auto-resets (default ``PRNGKey(0)``); ``horizon``: the
        episode's time limit (default the mode's)."""
        ps = MazeState(pos=jnp.stack([jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)]),
                       theta=jnp.asarray(heading, jnp.float32),
                       goal=jnp.zeros(2, jnp.float32) if goal is None else jnp.asarray(goal, jnp.float32),
                       wall_rgb=jnp.asarray(self._wall_rgb0 if wall_rgb is None else wall_rgb, jnp.float32))
        key = jax.random.PRNGKey(0) if key is None else key
        horizon = jnp.int32(self.config.horizon if horizon is None else horizon)
        return self.state_from(ps, key, horizon, jnp.int32(0))

    @property
    def wall_rgb0(self) -> np.ndarray:
        """float32[3]: the distractor wall's own colour in [0, 1] (before any re-colouring)."""
        return self._wall_rgb0.copy()

    def state_from(self, ps: MazeState, key: jax.Array, horizon: jax.Array, nan_resets: jax.Array) -> State:
        """A fresh episode state at ``ps`` (e.g. a chosen position and heading, for parity checks)."""
        obs = self.maze_obs(ps, self.render(ps), jnp.int32(0))
        zero = jnp.zeros((), jnp.float32)
        info = MazeInfo(rng=key, steps=jnp.int32(0), horizon=horizon, score=zero, episode_return=zero,
                        truncation=zero, nan=zero, nan_resets=nan_resets, bumped=zero,
                        end_reached=end_reached(ps.pos[0], ps.pos[1]).astype(jnp.float32), last_obs=obs,
                        last=EpisodeCounters(steps=jnp.int32(0), score=zero, episode_return=zero))
        return State(pipeline_state=ps, obs=obs, reward=zero, done=zero, metrics={}, info=info)

    def fresh_state(self, key, init_key, horizon, nan_resets, wall_rgb=None) -> State:
        return self.state_from(self.init_maze_state(init_key, wall_rgb), key, horizon, nan_resets)

    def _fresh_after(self, state: State, key: jax.Array, init_key: jax.Array) -> State:
        # spec 1.6: reset does not re-colour the distractor wall
        return self.fresh_state(key, init_key, state.info["horizon"], state.info["nan_resets"],
                                 state.pipeline_state.wall_rgb)

    # -------------------------------------------------------------------------------------------------------- step
    def bump(self, state: State, action: jax.Array) -> jax.Array:
        """spec 1.2 ``bump_detection``: whether ``action`` would be reverted, without moving (bool scalar)."""
        new = state.pipeline_state.pos + jnp.asarray(action, jnp.float32) * POS_MULTIPLIER
        return collides(new[0], new[1])

    def step_once(self, state: State, action: jax.Array) -> State:
        cfg = self.config
        ps = state.pipeline_state
        key, k_col = jax.random.split(state.info["rng"])
        a = jnp.asarray(action, jnp.float32)
        wall_rgb = ps.wall_rgb
        if cfg.distractor:  # spec 1.6: randint(0, 255) per channel at the start of every step
            wall_rgb = jax.random.randint(k_col, (3,), 0, 255).astype(jnp.float32) / 255.0
        moving = jnp.any(a != 0)
        theta = jnp.where(moving, jnp.arctan2(a[1], a[0]), ps.theta)
        new = ps.pos + a * POS_MULTIPLIER
        bumped = collides(new[0], new[1])
        pos = jnp.where(bumped, ps.pos, new)
        ps = ps.replace(pos=pos, theta=theta, wall_rgb=wall_rgb)
        steps = state.info["steps"] + 1
        obs = self.maze_obs(ps, self.render(ps), steps)
        timeout = steps >= state.info["horizon"]
        if cfg.mode == "task":  # spec 1.7: GoalWrapper's reward -(dist > 0.2); success = within 0.2 m once
            near = jnp.linalg.norm(pos - ps.goal) <= TARGET_RADIUS
            reward = -(~near).astype(jnp.float32)
            score = jnp.maximum(state.info["score"], near.astype(jnp.float32))
        else:  # spec 1.4: the env's own reward with no target, -int(has_bumped)
            reward = -bumped.astype(jnp.float32)
            score = state.info["score"]
        info = dict(state.info)
        info.update(rng=key, steps=steps, score=score, episode_return=state.info["episode_return"] + reward,
                    truncation=timeout.astype(jnp.float32), nan=jnp.zeros((), jnp.float32),
                    bumped=bumped.astype(jnp.float32), end_reached=end_reached(pos[0], pos[1]).astype(jnp.float32),
                    last_obs=obs)
        info["last"] = {k: info[k] for k in ("steps", "score", "episode_return")}
        return state.replace(pipeline_state=ps, obs=obs, reward=reward, done=timeout.astype(jnp.float32), info=info)

    # ------------------------------------------------------------------------------------------- exploration stats
    def explore_stats(self, state: State) -> dict[str, jax.Array]:
        """Per-agent quantities of the paper's Figure 6 after a step (before any reset): position, end reached."""
        return {"xy": state.info["last_obs"]["ground_truth"][..., :2], "end_reached": state.info["end_reached"] > 0}

    # ---- what the env offers (envs_mjx.base.Offers)
    @functools.cached_property
    def offers(self) -> Offers:
        return Offers(
            ground_truth=("x", "y", "theta"),
            score=Score("success within the horizon", 0.0, 1.0),  # spec 6.7
            testset=ScriptedTestset(mode="srl", decisions=EXPERT_DECISIONS, controller=expert),
            random_starts=RandomStarts(mode="srl", options=(("start", "random"), ("srl_horizon", EXPLOR_HORIZON)),
                                       policy=False),
            bump=self.bump,
            exploration=Exploration(extent=VISIT_EXTENT, walls=WALL_SEGMENTS, stats=self.explore_stats))


# ------------------------------------------------------------------------------------------------- declarations
VISIT_EXTENT = ((0.0, 4 * UNIT), (0.0, 3 * UNIT))  # x, y range of the visited-positions map: the outer rectangle
WALL_SEGMENTS = (((0.0, 0.0), (4 * UNIT, 0.0)), ((0.0, 3 * UNIT), (4 * UNIT, 3 * UNIT)), ((0.0, 0.0), (0.0, 3 * UNIT)),
                 ((UNIT, UNIT), (4 * UNIT, UNIT)), ((UNIT, 2 * UNIT), (4 * UNIT, 2 * UNIT)),
                 ((UNIT, UNIT), (UNIT, 2 * UNIT)), ((4 * UNIT, 0.0), (4 * UNIT, UNIT)),
                 ((4 * UNIT, 2 * UNIT), (4 * UNIT, 3 * UNIT)))  # the walls seen from above, as drawn on the map
EXPLOR_HORIZON = 50  # spec 5: RAE-explor episodes of 50..81 steps
EXPERT_DECISIONS = 480  # spec 8: the original's maze test set has >= 441 transitions
EXPERT_SPEED = 0.1  # |a| per axis of the expert path: 0.025 m per step, ~480 transitions through the U


def expert(gt: np.ndarray, t: int) -> np.ndarray:
    """spec 8: the expert trajectory through the U from the fixed start, along the corridors' centre lines:
    west along the top corridor, south through the connector, east along the bottom corridor past the end line
    (spec 1.8); one axis at a time, |a| = 0.1, never near a wall."""
    x, y = gt[0], gt[1]
    if y > 3.7 and x > 0.76:
        return np.array([-EXPERT_SPEED, 0.0], np.float32)
    if x < 0.8 and y > 0.76:
        return np.array([0.0, -EXPERT_SPEED], np.float32)
    if x < 5.4:
        return np.array([EXPERT_SPEED, 0.0], np.float32)
    return np.zeros(2, np.float32)
