"""The env contract shared by the MJX pixel environments.

A :class:`PixelEnv` is a ``brax.envs.base.Env``: ``reset(key) -> State`` and ``step(state, action) -> State`` are
pure, jittable and vmappable. One ``step`` is one decision of the original code (spec 2.2): the action is applied for
``action_repeat`` physics steps of 0.0165 s (each ``substeps`` MJX steps), a 96x96 frame is rendered after repeats
2, 3 and 4, each is resized to 64x64 as OpenCV's cubic resize does, and the three are stacked oldest first into
``obs['pixels']: uint8[9, 64, 64]``. At reset the reset frame is repeated three times.

``state.obs`` is a dict: ``pixels``, ``ground_truth``, ``time`` (decisions taken in this episode) and, where the env
has one, ``position``. ``state.info`` (an :class:`EnvInfo`) holds the counters (``steps``, ``horizon``, ``score``,
``nan_resets``, ...), the agent's key and ``last_obs``: the observation the step produced before an automatic reset
replaced it (equal to ``obs`` on every other step), which is what a learner must use as o_{t+1} when ``done``, and
``last``: the episode counters before that reset (the finished episode's length, score and return when ``done``).
The envs with physics add (a :class:`PhysicsInfo`) ``reward_terms``, the last physics step's reward terms,
``late_terms`` and the env's ``physics_info`` (the cheetah's ``feet_contact``).

The envs with physics build and check states through public methods: ``state_at(qpos, qvel)`` (a fresh state with its
observation), ``step_trace(state, action)`` (a decision and every physics step's qpos, qvel and reward terms) and
``physics_step(data, action, late)`` (one physics step of 0.0165 s: the new data, its reward terms and the late
terms to pass on).

Finished agents (time limit, NaN state, and in task mode the env's own termination) are reset inside ``step``
(``step_once``, then ``reset_done`` where ``done``). For batches use :class:`envs_mjx.wrappers.VecEnv`, which resets
only when some agent is done.

``env.offers`` (an :class:`envs_mjx.offers.Offers`) declares the task data an env has beyond the contract: the names of its
ground-truth components, its score and the original's normalisation, its scripted test trajectory, its random starts
for exploration data, a bump test and an exploration map (None where the env has none). Learners read these
declarations instead of asking which env they have.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import ClassVar, TypedDict

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from envs_mjx import render as rnd
from envs_mjx.offers import (Controller, Exploration, Offers, RandomStarts, Score,  # noqa: F401 (the contract's names)
                             ScriptedTestset)
from envs_mjx.resize import resize_cubic_uint8

MODES = ("srl", "task")
PHYSICS_DT = 0.0165  # spec 2.2: one physics step of the original


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Options every env takes; ``envs_mjx.make(name, key=value)`` overrides them by name."""

    mode: str = "srl"  # 'srl': reward-free pretraining, fixed initial state; 'task': the RL task
    action_repeat: int = 4  # spec 2.2
    n_stack: int = 3  # frames after repeats 2, 3, 4
    render_size: int = 96  # spec 2.3: rendered at 96x96 ...
    image_size: int = 64  # ... then resized to 64x64 (cubic)
    substeps: int = 1  # MJX steps per physics step of 0.0165 s
    srl_horizon: int = 500  # spec 3.1: episodes of 500..531 decisions in srl mode
    srl_stagger: int = 31  # VecEnv spreads horizons over srl_horizon + [0, srl_stagger]
    task_horizon: int = 250  # spec 2.4: 1000 physics steps = 250 decisions
    terminate_on_fall: bool = True  # task mode only: the env's own termination (cheetah's alive rule)
    # raise on actions outside [-1, 1]: a host callback inside jit, which keeps the step's programs out of JAX's
    # persistent compilation cache (each process compiles them again); the trainers and the transfer turn it off
    check_actions: bool = True
    solver_iterations: int = 0  # > 0 overrides the model's <option iterations>
    ls_iterations: int = 0  # > 0 overrides the model's <option ls_iterations>
    fovy: float = 60.0  # spec 2.3
    pixels: bool = True  # False: no rendering at all, the frames are zeros (state-based baselines, spec 7)

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; valid modes: {list(MODES)}")
        if self.action_repeat < self.n_stack or self.n_stack < 1:
            raise ValueError(f"need 1 <= n_stack ({self.n_stack}) <= action_repeat ({self.action_repeat})")
        for k in ("substeps", "render_size", "image_size", "srl_horizon", "task_horizon"):
            if getattr(self, k) < 1:
                raise ValueError(f"{k} must be >= 1, got {getattr(self, k)}")

    @property
    def horizon(self) -> int:
        return self.srl_horizon if self.mode == "srl" else self.task_horizon


def resize_planes(planes: jax.Array, size: int) -> jax.Array:
    """uint8[3, R, R] channel planes -> uint8[3, size, size], as cv2.INTER_CUBIC on the interleaved image (each plane
    is a one-channel image; IPP treats 1 and 3 channels alike). Planes in, planes out: no interleaving pass."""
    if planes.shape[-1] == size:
        return planes
    return resize_cubic_uint8(planes[..., None], (size, size))[..., 0]


def asset_path(name: str) -> str:
    return os.path.join(os.path.dirname(__file__), "assets", name)


def check_range(action: np.ndarray) -> None:
    """Raises ValueError unless every value of ``action`` is finite and in [-1, 1]."""
    a = np.asarray(action)
    if not np.all(np.isfinite(a)) or np.any(np.abs(a) > 1.0):
        bad = a[~np.isfinite(a) | (np.abs(a) > 1.0)]
        raise ValueError(f"actions must lie in [-1, 1]; got values {bad.ravel()[:8].tolist()}")


# ------------------------------------------------------------------------------------------------ state.info
class EpisodeCounters(TypedDict):
    steps: jax.Array  # int32: decisions of the episode
    score: jax.Array  # float32: as the original scores the task (the return, or the cheetah's progress)
    episode_return: jax.Array  # float32


class EnvInfo(TypedDict):
    """``state.info`` of every env (a dict, typed: it is part of every saved training carry, whose checkpoints name
    their leaves by these keys)."""

    rng: jax.Array  # the agent's key, for its automatic resets
    steps: jax.Array  # int32: decisions in the current episode
    horizon: jax.Array  # int32: the episode's time limit
    score: jax.Array  # float32: accumulated as the original scores the task
    episode_return: jax.Array  # float32
    truncation: jax.Array  # float32: 1 when done came from the time limit
    nan: jax.Array  # float32: 1 when the state went NaN at this step (and was reset)
    nan_resets: jax.Array  # int32: NaN states reset so far
    last_obs: dict[str, jax.Array]  # the observation this step produced, before an automatic reset
    last: EpisodeCounters  # ditto, the counters (the finished episode's on ``done``)


class PhysicsInfo(EnvInfo):
    """``state.info`` of the envs with physics (pendulum, cheetah): the reward's terms of the last physics step, and
    the env's ``physics_info`` keys (typed by the env's own subclass, e.g. the cheetah's ``CheetahInfo``)."""

    reward_terms: dict[str, jax.Array]  # float32 each: the last physics step's terms (reward = action_repeat x sum)
    late_terms: dict[str, jax.Array]  # fresh values of the terms the next physics step reports (``late_terms``)


# ------------------------------------------------------------------------------------------- what an env offers


class PixelEnv(Env):
    """Base class: subclasses give the model file, the initial state, rewards and the state observations."""

    xml: ClassVar[str]
    track_body: ClassVar[str]  # the camera follows this body in x and y (spec 2.3)
    config_cls: ClassVar[type[EnvConfig]] = EnvConfig
    score_is_progress: ClassVar[bool] = False  # info['score']: accumulated progress (True) or the return
    unsupported_options: ClassVar[tuple[str, ...]] = ()  # EnvConfig fields that mean nothing for this env

    def __init__(self, config: EnvConfig):
        self.config = config
        mj = mujoco.MjModel.from_xml_path(asset_path(self.xml))
        mj.opt.timestep = PHYSICS_DT / config.substeps
        if config.solver_iterations > 0:
            mj.opt.iterations = config.solver_iterations
        if config.ls_iterations > 0:
            mj.opt.ls_iterations = config.ls_iterations
        self.mj_model = mj
        self.model = mjx.put_model(mj, impl="jax")
        data0 = mujoco.MjData(mj)
        mujoco.mj_forward(mj, data0)
        self._cam_id = 0
        self._track_id = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, self.track_body)
        self._track_xpos0 = np.asarray(data0.xpos[self._track_id], np.float32)
        self._cam_pos0 = np.asarray(data0.cam_xpos[self._cam_id], np.float32)
        self._cam_mat0 = np.asarray(data0.cam_xmat[self._cam_id].reshape(3, 3), np.float32)
        self.scene = rnd.make_scene(mj)
        self._rays = rnd.camera_rays(config.render_size, config.render_size, config.fovy)
        self._qpos0 = np.asarray(mj.qpos0, np.float32)

    # ----------------------------------------------------------------------------------------------- subclass hooks
    def init_qpos_qvel(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Initial (qpos, qvel) for the config's mode."""
        raise NotImplementedError

    def reward_terms(self, before: mjx.Data, after: mjx.Data, action: jax.Array) -> dict[str, jax.Array]:
        """The terms of one physics step's reward (their sum is the reward; ``progress``, where the env has it, is
        what ``score_is_progress`` accumulates)."""
        raise NotImplementedError

    @property
    def late_terms(self) -> tuple[str, ...]:
        """Reward terms reported one physics step late, as the original does (0 on the first step after a reset)."""
        return ()

    def physics_info(self, data: mjx.Data) -> dict[str, jax.Array]:
        """Extra per-step quantities of the state (e.g. the cheetah's feet contacts), put in ``info``."""
        return {}

    def state_obs(self, data: mjx.Data) -> dict[str, jax.Array]:
        """``ground_truth`` (and ``position`` where defined) of the current state."""
        raise NotImplementedError

    def terminated(self, data: mjx.Data) -> jax.Array:
        """The env's own termination in task mode (bool scalar); False by default."""
        return jnp.zeros((), bool)

    @property
    def offers(self) -> Offers:
        """What the env declares beyond the step contract (:class:`Offers`); each env defines it."""
        raise NotImplementedError

    # --------------------------------------------------------------------------------------------------- properties
    @property
    def action_size(self) -> int:
        return int(self.mj_model.nu)

    @property
    def observation_size(self) -> dict[str, tuple[int, ...]]:
        c = self.config
        sizes = {"pixels": (3 * c.n_stack, c.image_size, c.image_size), "time": (1,)}
        data = mjx.make_data(self.model, impl="jax")
        sizes.update({k: tuple(v.shape) for k, v in jax.eval_shape(self.state_obs, data).items()})
        return sizes

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        """Seconds per decision."""
        return PHYSICS_DT * self.config.action_repeat

    # ------------------------------------------------------------------------------------------------------ physics
    def physics_substep(self, data: mjx.Data) -> mjx.Data:
        """One MJX step of ``timestep = 0.0165 / substeps`` (a hook: the PyBullet-like envs add their forces)."""
        return mjx.step(self.model, data)

    @property
    def fresh_link_poses(self) -> bool:
        """Whether body poses are recomputed after each physics step (False: they lag one sub-step behind the
        joints, as PyBullet's link states read without forward kinematics)."""
        return True

    def _physics_step(self, data: mjx.Data, ctrl: jax.Array) -> mjx.Data:
        """One physics step of the original (0.0165 s) under ``ctrl``."""
        data = data.replace(ctrl=ctrl)

        def sub(d, _):
            return self.physics_substep(d), None

        data, _ = jax.lax.scan(sub, data, None, length=self.config.substeps)
        return mjx.kinematics(self.model, data) if self.fresh_link_poses else data

    def physics_step(self, data: mjx.Data, action: jax.Array, late: dict[str, jax.Array] | None = None
                     ) -> tuple[mjx.Data, dict[str, jax.Array], dict[str, jax.Array]]:
        """One physics step of the original (0.0165 s) under ``action`` (clipped to [-1, 1]).

        Returns the new data, the step's reward terms (as reported: the ``late_terms`` are the previous step's)
        and the fresh values of the ``late_terms`` to pass as ``late`` to the next step (None: zeros, as after a
        reset)."""
        ctrl = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        new = self._physics_step(data, ctrl)
        # float32, not weak-typed (a term like ``where(c, 1.0, -1.0)`` is): the state a step returns has the types of
        # the reset's, so a jitted step is not traced and compiled again on its own output
        terms = {k: jnp.asarray(v).astype(jnp.float32) for k, v in self.reward_terms(data, new, ctrl).items()}
        fresh = {k: terms[k] for k in self.late_terms}
        for k in self.late_terms:
            terms[k] = jnp.zeros_like(terms[k]) if late is None else late[k]
        return new, terms, fresh

    def data_at(self, qpos: jax.Array, qvel: jax.Array) -> mjx.Data:
        """MJX data at (qpos, qvel), forward dynamics computed."""
        data = mjx.make_data(self.model, impl="jax")
        data = data.replace(qpos=jnp.asarray(qpos, jnp.float32).reshape(data.qpos.shape),
                            qvel=jnp.asarray(qvel, jnp.float32).reshape(data.qvel.shape))
        return mjx.forward(self.model, data)

    def _init_data(self, key: jax.Array) -> mjx.Data:
        return self.data_at(*self.init_qpos_qvel(key))

    def state_at(self, qpos: jax.Array, qvel: jax.Array, key: jax.Array | None = None) -> State:
        """A fresh episode's state at (qpos, qvel) with its observation (the frame repeated, as at reset);
        ``key``: the state's PRNG key for later auto-resets (default ``PRNGKey(0)``)."""
        key = jax.random.PRNGKey(0) if key is None else key
        return self._state_from_data(self.data_at(qpos, qvel), key, jnp.int32(self.config.horizon), jnp.int32(0))

    # ------------------------------------------------------------------------------------------------------ pixels
    def camera(self, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """Camera position and frame: the model's camera moved with the tracked body in x and y (spec 2.3)."""
        shift = (data.xpos[self._track_id] - self._track_xpos0) * jnp.array([1.0, 1.0, 0.0])
        return self._cam_pos0 + shift, jnp.asarray(self._cam_mat0)

    def render_full(self, data: mjx.Data, channels_first: bool = False) -> tuple[jax.Array, jax.Array]:
        """Full-size frame: uint8[R, R, 3] (or [3, R, R]) and the geom-id image int32[R, R]."""
        pos, mat = self.camera(data)
        return rnd.render(self.scene, self._rays, data.geom_xpos, data.geom_xmat, pos, mat,
                          channels_first=channels_first)

    def render(self, data: mjx.Data) -> jax.Array:
        """Observation frame uint8[3, 64, 64] (channels first): rendered at 96x96 and resized as cv2.INTER_CUBIC
        does (spec 1.3, 13)."""
        size = self.config.image_size
        if not self.config.pixels:
            return jnp.zeros((3, size, size), jnp.uint8)
        return resize_planes(self.render_full(data, channels_first=True)[0], size)

    @staticmethod
    def _stack(frames: jax.Array) -> jax.Array:
        """uint8[n, 3, H, W] -> uint8[3n, H, W], oldest first."""
        n, c, h, w = frames.shape
        return frames.reshape(n * c, h, w)

    # ------------------------------------------------------------------------------------------------ observations
    def _obs(self, data: mjx.Data, pixels: jax.Array, steps: jax.Array) -> dict[str, jax.Array]:
        obs = {k: jnp.asarray(v, jnp.float32) for k, v in self.state_obs(data).items()}
        obs["pixels"] = pixels
        obs["time"] = steps.astype(jnp.float32)[None]
        return obs

    # ------------------------------------------------------------------------------------------------------- reset
    def reset(self, rng: jax.Array) -> State:
        """A new episode. ``rng``: a PRNG key; the returned state carries its own key for later auto-resets."""
        key, init_key = jax.random.split(rng)
        return self.fresh_state(key, init_key, jnp.int32(self.config.horizon), jnp.int32(0))

    def fresh_state(self, key: jax.Array, init_key: jax.Array, horizon: jax.Array, nan_resets: jax.Array) -> State:
        """A new episode from the initial state of ``init_key``; ``key`` is the agent's key for its later resets."""
        return self._state_from_data(self._init_data(init_key), key, horizon, nan_resets)

    def _zero_terms(self, data: mjx.Data) -> dict[str, jax.Array]:
        act = jnp.zeros(self.action_size, jnp.float32)
        shapes = jax.eval_shape(self.reward_terms, data, data, act)
        return {k: jnp.zeros(v.shape, jnp.float32) for k, v in shapes.items()}

    def _state_from_data(self, data: mjx.Data, key: jax.Array, horizon: jax.Array, nan_resets: jax.Array) -> State:
        frame = self.render(data)
        pixels = self._stack(jnp.broadcast_to(frame, (self.config.n_stack,) + frame.shape))
        obs = self._obs(data, pixels, jnp.int32(0))
        zero = jnp.zeros((), jnp.float32)
        terms = self._zero_terms(data)
        info = PhysicsInfo(rng=key, steps=jnp.int32(0), horizon=horizon, score=zero, episode_return=zero,
                           truncation=zero, nan=zero, nan_resets=nan_resets, last_obs=obs,
                           last=EpisodeCounters(steps=jnp.int32(0), score=zero, episode_return=zero),
                           reward_terms=terms, late_terms={k: terms[k] for k in self.late_terms},
                           **{k: jnp.asarray(v, jnp.float32) for k, v in self.physics_info(data).items()})
        return State(pipeline_state=data, obs=obs, reward=zero, done=zero, metrics={}, info=info)

    episode_end_keys: ClassVar[tuple[str, ...]] = ("last_obs", "last", "truncation", "nan")

    def _fresh_after(self, state: State, key: jax.Array, init_key: jax.Array) -> State:
        """The fresh episode that replaces the finished ``state`` (a hook: the maze keeps its wall colour)."""
        return self.fresh_state(key, init_key, state.info["horizon"], state.info["nan_resets"])

    @property
    def fixed_start(self) -> bool:
        """Whether every episode starts from the same state (srl mode): then the reset needs no new render."""
        return self.config.mode == "srl"

    def reset_done(self, state: State, template: State | None = None) -> State:
        """The state after ``step`` replaced a finished episode by a fresh one (``last_obs`` keeps the old obs).

        ``template``: a fresh state computed once (when ``fixed_start``), reused instead of a new init and render.
        """
        key, init_key = jax.random.split(state.info["rng"])
        if template is None:
            new = self._fresh_after(state, key, init_key)
        else:
            new = template
        info = dict(new.info)
        info.update(rng=key, horizon=state.info["horizon"], nan_resets=state.info["nan_resets"])
        for k in self.episode_end_keys:  # what the finished episode ended with
            info[k] = state.info[k]
        return new.replace(info=info, reward=state.reward, done=state.done)

    # -------------------------------------------------------------------------------------------------------- step
    def check_action(self, action: jax.Array, batch_shape: tuple[int, ...] = ()) -> jax.Array:
        """Raises on a wrong shape (at trace time) or, with ``check_actions``, on values outside [-1, 1]."""
        want = batch_shape + (self.action_size,)
        if tuple(np.shape(action)) != want:
            raise ValueError(f"action has shape {tuple(np.shape(action))}; expected {want} "
                             f"(action_size={self.action_size})")
        if self.config.check_actions:
            if isinstance(action, jax.core.Tracer):
                jax.debug.callback(check_range, action)
            else:
                check_range(np.asarray(action))
        return jnp.asarray(action, jnp.float32)

    def step(self, state: State, action: jax.Array) -> State:
        """One decision (action repeat + frame stack), with an automatic reset of a finished episode."""
        action = self.check_action(action)
        state = self.step_once(state, action)
        return jax.lax.cond(state.done > 0, self.reset_done, lambda s: s, state)

    def step_once(self, state: State, action: jax.Array) -> State:
        """One decision without the reset: ``done`` says whether the episode ended (time, NaN, termination)."""
        return self._decision(state, action)[0]

    def step_trace(self, state: State, action: jax.Array) -> tuple[State, dict]:
        """One decision (no automatic reset) and its physics steps: ``qpos`` [action_repeat, nq], ``qvel``
        [action_repeat, nv] after each physics step, and each step's ``reward_terms`` [action_repeat]."""
        action = self.check_action(action)
        return self._decision(state, action, trace=True)

    def _decision(self, state: State, action: jax.Array, trace: bool = False) -> tuple[State, dict]:
        cfg = self.config
        ctrl = jnp.clip(action, -1.0, 1.0)

        pre = cfg.action_repeat - cfg.n_stack  # the frames of the first repeats are discarded (spec 2.2)
        size = cfg.image_size

        def physics(carry, i):
            # one scan over the decision's physics steps (one copy of the physics in the program, not one per
            # phase): the first ``pre`` steps add their progress to the carry, the last ``n_stack`` render
            data, late, progress = carry
            data, terms, late = self.physics_step(data, ctrl, late)
            reward = sum(terms.values())
            step_progress = terms.get("progress", jnp.zeros(()))
            # the stacked steps' progress is summed below (in the order of the original code)
            progress = jnp.where(i < pre, progress + step_progress, progress) if pre else progress
            if pre and cfg.pixels:
                frame = jax.lax.cond(i >= pre, self.render, lambda d: jnp.zeros((3, size, size), jnp.uint8), data)
            else:
                frame = self.render(data)
            out = {"terms": terms, "progress": step_progress, "reward": reward, "frame": frame}
            if trace:
                out.update(qpos=data.qpos, qvel=data.qvel)
            return (data, late, progress), out

        carry = (state.pipeline_state, state.info["late_terms"], jnp.zeros((), jnp.float32))
        carry, steps_out = jax.lax.scan(physics, carry, jnp.arange(cfg.action_repeat))
        stacked = jax.tree.map(lambda x: x[pre:], steps_out)
        rewards = stacked["reward"]
        data, late, progress = carry
        progress = progress + stacked["progress"].sum()
        frames = stacked["frame"]
        terms = jax.tree.map(lambda x: x[-1], stacked["terms"])
        reward = cfg.action_repeat * rewards[-1]  # spec 2.4: 4 x the last physics step's reward
        bad = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)))
        reward = jnp.where(bad, 0.0, reward)
        progress = jnp.where(bad, 0.0, progress)
        steps = state.info["steps"] + 1
        timeout = steps >= state.info["horizon"]
        done = timeout | bad
        if cfg.mode == "task" and cfg.terminate_on_fall:
            done |= self.terminated(data)
        obs = self._obs(data, self._stack(frames), steps)
        # a NaN state never leaks: its state observations are zeroed, its frames replaced by the previous ones
        obs = {k: jnp.where(bad, state.obs[k] if k == "pixels" else jnp.zeros_like(v), v) for k, v in obs.items()}
        info = dict(state.info)
        info.update(
            steps=steps,
            score=state.info["score"] + (progress if self.score_is_progress else reward),
            episode_return=state.info["episode_return"] + reward,
            truncation=(timeout & ~bad).astype(jnp.float32),
            nan=bad.astype(jnp.float32),
            nan_resets=state.info["nan_resets"] + bad.astype(jnp.int32),
            last_obs=obs,
            reward_terms=terms,
            late_terms=late,
            **{k: jnp.asarray(v, jnp.float32) for k, v in self.physics_info(data).items()},
        )
        info["last"] = {k: info[k] for k in ("steps", "score", "episode_return")}
        new = state.replace(pipeline_state=data, obs=obs, reward=reward.astype(jnp.float32),
                            done=done.astype(jnp.float32), info=info)
        if not trace:
            return new, {}
        return new, {"qpos": steps_out["qpos"], "qvel": steps_out["qvel"], "reward_terms": steps_out["terms"]}


@functools.lru_cache(maxsize=None)
def config_fields(cls: type[EnvConfig]) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))

