"""The MJX pixel environments, parameterised over every env (CPU)."""

from __future__ import annotations

import dataclasses
import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx

NAMES = ["cheetah", "pendulum"]  # the physics envs (the maze, kinematic and 3-channel, has tests/test_maze.py)
GT_DIM = {"pendulum": 5, "cheetah": 18}
B = 2


@dataclasses.dataclass
class Compiled:
    """One env's jitted functions, compiled once per test module: two step programs per env (a physics env's step
    takes a minute of CPU to compile). The single-agent API (``env``) is traced, and its values are checked through
    the VecEnv, which vmaps the same functions (``step_once``, ``reset_done``)."""

    name: str
    env: envs_mjx.PixelEnv  # srl mode, single agent
    task_env: envs_mjx.PixelEnv
    vreset: callable  # jit(vmap(reset)) of the task-mode env
    vstep: callable
    vec: envs_mjx.VecEnv  # srl mode, B agents, short staggered horizons
    vec_reset: callable
    vec_step: callable


@functools.cache
def vec_programs(name: str):
    """Env ``name`` (srl mode, with its frames) as a VecEnv of B agents with short staggered horizons, and its
    jitted reset and step: built once per module, for the pixel tests and the contract tests alike (the
    cheetah's vectorised step alone takes minutes of CPU to compile)."""
    vec = envs_mjx.make(name, num_envs=B, srl_horizon=3, srl_stagger=2)
    return vec, jax.jit(vec.reset), jax.jit(vec.step)


@pytest.fixture(scope="module", params=NAMES)
def c(request) -> Compiled:
    name = request.param
    env = envs_mjx.make(name)
    task = envs_mjx.make(name, mode="task")
    return Compiled(name, env, task, jax.jit(jax.vmap(task.reset)), jax.jit(jax.vmap(task.step)),
                    *vec_programs(name))


def test_names_lists_both_envs():
    assert {"pendulum", "cheetah"} <= set(envs_mjx.names())


def _check_obs(name, obs, batch=()):
    assert obs["pixels"].shape == batch + (9, 64, 64) and obs["pixels"].dtype == jnp.uint8
    assert obs["ground_truth"].shape == batch + (GT_DIM[name],) and obs["ground_truth"].dtype == jnp.float32
    assert obs["time"].shape == batch + (1,)
    if name == "pendulum":
        assert obs["position"].shape == batch + (3,)
    else:
        assert "position" not in obs


def first(tree):
    """Agent 0 of a batched state."""
    return jax.tree.map(lambda x: x[0], tree)


def unlimited(s):
    """The VecEnv's state with no time limit for its agents (the horizon is state data), for long single runs."""
    return s.replace(info={**s.info, "horizon": jnp.full((B,), 1_000_000, jnp.int32)})


def test_single_agent_reset_step_shapes(c):
    key = jax.random.PRNGKey(0)
    s = jax.eval_shape(c.env.reset, key)
    _check_obs(c.name, s.obs)
    s2 = jax.eval_shape(c.env.step, s, jax.ShapeDtypeStruct((c.env.action_size,), jnp.float32))
    _check_obs(c.name, s2.obs)
    assert s2.reward.shape == () and s2.reward.dtype == jnp.float32
    assert c.env.observation_size["pixels"] == (9, 64, 64)
    # one agent of the VecEnv (the same functions, vmapped) has the single agent's state, leaf by leaf
    vs = c.vec_reset(key)
    assert jax.tree.structure(vs) == jax.tree.structure(s) == jax.tree.structure(s2)
    for one, batched in zip(jax.tree.leaves(s), jax.tree.leaves(vs)):
        assert (B,) + one.shape == batched.shape and one.dtype == batched.dtype
    px = np.asarray(vs.obs["pixels"][0])
    assert np.array_equal(px[0:3], px[3:6]) and np.array_equal(px[3:6], px[6:9]), "reset frame repeated 3 times"
    vs2 = c.vec_step(vs, jnp.zeros((B, c.env.action_size)))
    assert int(vs2.info["steps"][0]) == 1 and float(vs2.obs["time"][0, 0]) == 1.0


def test_srl_mode_is_reward_free_and_fixed_start(c):
    s = [c.vec_reset(jax.random.PRNGKey(k)) for k in (0, 1)]  # four agents, four keys
    px = [np.asarray(x.obs["pixels"][i]) for x in s for i in range(B)]
    assert all(np.array_equal(px[0], p) for p in px[1:]), "fixed initial state"
    assert c.env.config.horizon == 500


def test_vmap_shapes_and_determinism(c):
    keys = jax.random.split(jax.random.PRNGKey(3), B)
    a = jax.random.uniform(jax.random.PRNGKey(4), (B, c.task_env.action_size), minval=-1, maxval=1)
    runs = []
    for _ in range(2):
        s = c.vreset(keys)
        s = c.vstep(s, a)
        runs.append(s)
    _check_obs(c.name, runs[0].obs, (B,))
    assert runs[0].reward.shape == (B,)
    for x, y in zip(jax.tree.leaves(runs[0]), jax.tree.leaves(runs[1])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # task mode: the two agents start from different random states
    q = np.asarray(runs[0].pipeline_state.qpos)
    assert not np.allclose(q[0], q[1])
    assert int(runs[0].info["horizon"][0]) == 250


def test_random_rollout_has_no_nan(c):
    s = c.vreset(jax.random.split(jax.random.PRNGKey(5), B))
    key = jax.random.PRNGKey(6)
    for t in range(25):
        a = jax.random.uniform(jax.random.fold_in(key, t), (B, c.task_env.action_size), minval=-1, maxval=1)
        s = c.vstep(s, a)
        for k, v in s.obs.items():
            assert np.all(np.isfinite(np.asarray(v, np.float32))), k
        assert np.all(np.isfinite(np.asarray(s.reward)))
    assert int(np.sum(np.asarray(s.info["nan_resets"]))) == 0


def _settle(c, steps):
    """``steps`` zero-action decisions from the srl start (the VecEnv's agents, equal: a fixed start)."""
    s = unlimited(c.vec_reset(jax.random.PRNGKey(0)))
    for _ in range(steps):
        s = c.vec_step(s, jnp.zeros((B, c.env.action_size)))
    return s


def test_frames_change_when_the_body_moves_and_not_otherwise(c):
    settle = {"pendulum": 1, "cheetah": 150}[c.name]  # the cheetah starts in the air: let it land and settle
    s = _settle(c, settle)
    zeros, ones = jnp.zeros((B, c.env.action_size)), jnp.ones((B, c.env.action_size))
    still = c.vec_step(s, zeros)
    moved_m = np.abs(np.asarray(still.pipeline_state.geom_xpos) - np.asarray(s.pipeline_state.geom_xpos)).max()
    assert moved_m < 2e-3, moved_m  # (nearly) at rest: MuJoCo's soft contacts still creep a little
    px0 = np.asarray(s.obs["pixels"][0, 6:9])
    changed_still = np.mean(np.any(np.asarray(still.obs["pixels"][0, 6:9]) != px0, axis=0))
    moved = s
    for _ in range(3):
        moved = c.vec_step(moved, ones)
    changed_moved = np.mean(np.any(np.asarray(moved.obs["pixels"][0, 6:9]) != px0, axis=0))
    assert changed_still < 0.005, changed_still
    assert changed_moved > 0.02, changed_moved
    # pixels are a function of the state alone
    frame_a = np.asarray(jax.jit(c.env.render)(first(still.pipeline_state)))
    assert np.array_equal(frame_a, np.asarray(still.obs["pixels"][0, 6:9]))


def test_vecenv_auto_reset_with_staggered_horizons(c):
    assert list(c.vec.horizons) == [3, 5]
    s0 = c.vec_reset(jax.random.PRNGKey(0))
    s = s0
    zeros = jnp.zeros((B, c.vec.action_size))
    dones = []
    for t in range(5):
        s = c.vec_step(s, zeros)
        dones.append(np.asarray(s.done))
        if t == 2:  # agent 0 finished its 3-decision episode: obs is a fresh reset, last_obs the final frame
            assert int(s.info["last"]["steps"][0]) == 3 and int(s.info["steps"][0]) == 0
            np.testing.assert_array_equal(np.asarray(s.obs["pixels"][0]), np.asarray(s0.obs["pixels"][0]))
            assert float(s.obs["time"][0, 0]) == 0.0 and float(s.info["last_obs"]["time"][0, 0]) == 3.0
            np.testing.assert_array_equal(np.asarray(s.pipeline_state.qpos[0]), np.asarray(s0.pipeline_state.qpos[0]))
    dones = np.array(dones)
    np.testing.assert_array_equal(dones[:, 0], [0, 0, 1, 0, 0])
    np.testing.assert_array_equal(dones[:, 1], [0, 0, 0, 0, 1])
    assert float(s.info["truncation"][1]) == 1.0


def test_nan_state_is_reset_and_counted(c):
    s = c.vec_reset(jax.random.PRNGKey(0))
    qvel = s.pipeline_state.qvel.at[0].set(jnp.nan)
    s = s.replace(pipeline_state=s.pipeline_state.replace(qvel=qvel))
    s = c.vec_step(s, jnp.zeros((B, c.vec.action_size)))
    assert np.asarray(s.done).tolist() == [1.0, 0.0]
    assert np.asarray(s.info["nan_resets"]).tolist() == [1, 0]
    assert float(s.info["nan"][0]) == 1.0 and float(s.reward[0]) == 0.0
    for leaf in jax.tree.leaves((s.obs, s.info["last_obs"], s.pipeline_state.qpos, s.pipeline_state.qvel)):
        assert np.all(np.isfinite(np.asarray(leaf, np.float32)))
    assert int(s.info["steps"][0]) == 0 and int(s.info["last"]["steps"][0]) == 1 and float(s.obs["time"][0, 0]) == 0


def test_bad_inputs_name_the_value_and_the_choices(c):
    with pytest.raises(ValueError, match=r"unknown env 'hopper'.*cheetah.*pendulum"):
        envs_mjx.make("hopper")
    with pytest.raises(ValueError, match=r"unknown mode 'rl'.*srl.*task"):
        envs_mjx.make(c.name, mode="rl")
    with pytest.raises(ValueError, match=r"unknown option.*'substep'.*substeps"):
        envs_mjx.make(c.name, substep=2)
    s = jax.eval_shape(c.env.reset, jax.random.PRNGKey(0))
    n = c.env.action_size
    with pytest.raises(ValueError, match=rf"shape \({n + 1},\); expected \({n},\)"):  # at trace time
        jax.eval_shape(c.env.step, s, jnp.zeros(n + 1))
    with pytest.raises(ValueError, match=r"must lie in \[-1, 1\].*2\.0"):
        c.env.check_action(np.full(n, 2.0, np.float32))
    vs = c.vec_reset(jax.random.PRNGKey(0))
    with pytest.raises(Exception, match=r"must lie in \[-1, 1\]"):  # inside jit: raised by a host callback
        # float32, not jnp.full's weak type: a weak-typed argument is another signature, i.e. another compile
        jax.block_until_ready(c.vec_step(vs, jnp.full((B, n), 1.5, jnp.float32)))
    with pytest.raises(ValueError, match=r"shape \(3, \d\); expected \(2, \d\)"):
        c.vec_step(vs, jnp.zeros((3, n)))


def _pendulum_energy_pump(gt: np.ndarray) -> float:
    """Energy-pumping swing-up: push the cart against theta_dot * cos(theta) until the pole has the energy of the
    top, with a weak pull of the cart towards the centre of the rail."""
    x, xd, cos, sin, thd = gt
    m, inertia, lc, g = 5.018592, 0.2665395 + 5.018592 * 0.3**2, 0.3, 9.8  # pole mass, inertia at the hinge
    energy = 0.5 * inertia * thd**2 + m * g * lc * (cos - 1.0)  # 0 at rest on top
    target = 2.0
    a = -np.sign(thd * cos) * min(1.0, abs(target - energy)) * np.sign(target - energy) - 0.3 * x - 0.03 * xd
    return float(np.clip(a, -1, 1))


@pytest.mark.parametrize("c", ["pendulum"], indirect=True)
def test_pendulum_swings_up_with_energy_pumping(c):
    s = unlimited(c.vec_reset(jax.random.PRNGKey(0)))
    best = -1.0
    for t in range(250):
        a = 1.0 if t == 0 else _pendulum_energy_pump(np.asarray(s.obs["ground_truth"][0]))
        s = c.vec_step(s, jnp.full((B, 1), a, jnp.float32))
        best = max(best, float(s.obs["ground_truth"][0, 2]))
    assert best > 0.95, best  # the pole reached the top: the hinge is unlimited and the force strong enough


@pytest.mark.parametrize("c", ["cheetah"], indirect=True)
def test_cheetah_lands_on_its_feet(c):
    s = first(_settle(c, 40))  # 2.6 s of zero action
    data = s.pipeline_state
    mj = c.env.mj_model
    import mujoco

    gid = {mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_GEOM, g): g for g in range(mj.ngeom)}
    z_torso = float(data.xpos[1, 2])
    gt = np.asarray(s.obs["ground_truth"])
    pitch = gt[5]
    # PyBullet (the original's engine, same model) comes to rest at torso z = 0.304 on bfoot, ffoot and fshin;
    # MJX lands at the same height (it later buckles the back ankle the other way, see README "Parity")
    assert 0.28 < z_torso < 0.33, z_torso
    assert abs(pitch) < 0.6, pitch
    lowest = {n: float(data.geom_xpos[g, 2]) for n, g in gid.items() if n != "floor"}
    assert min(lowest["bfoot"], lowest["ffoot"]) < min(lowest["torso"], lowest["head"]) - 0.15
    assert float(s.reward) > 0  # alive


REFERENCE = os.path.join(os.path.dirname(__file__), "data", "reference")


def test_initial_frame_is_close_to_the_original(c):
    """Our first observation against the original PyBullet frame (tests/data/reference, 64x64 upscaled 4x)."""
    import imageio.v2 as imageio

    ref = imageio.imread(os.path.join(REFERENCE, f"{c.name}_init.png"))[::4, ::4, :3].astype(np.float64)
    ours = np.asarray(c.vec_reset(jax.random.PRNGKey(0)).obs["pixels"][0, 6:9]).transpose(1, 2, 0).astype(np.float64)
    psnr = 10 * np.log10(255.0**2 / np.mean((ours - ref) ** 2))
    assert psnr > 25.0, psnr  # 27-28 dB: same silhouettes and floor, flat-plus-Lambert shading


# ----------------------------------------------------------------------------- the contract, over every env
ALL = envs_mjx.names()


@pytest.fixture(scope="module", params=ALL)
def bare(request):
    """Env ``name`` with two agents of short staggered horizons (:func:`vec_programs`: the pixel tests' programs);
    its jitted reset, step and batched bump test."""
    name = request.param
    vec, reset, step = vec_programs(name)
    bump = None if vec.offers.bump is None else jax.jit(vec.offers.bump)
    return name, vec, reset, step, bump


def test_registry_lists_every_env_and_names_them_back():
    assert {"pendulum", "cheetah", "maze"} <= set(ALL)
    for name in ALL:
        env = envs_mjx.make(name, pixels=False)
        assert envs_mjx.name_of(env) == name and envs_mjx.name_of(envs_mjx.VecEnv(env, 1)) == name


def test_contract_observations_auto_reset_and_declared_layout(bare):
    name, vec, reset, step, _ = bare
    offers = vec.offers
    s = reset(jax.random.PRNGKey(0))
    sizes = vec.observation_size
    assert set(s.obs) == set(sizes), (name, sorted(s.obs), sorted(sizes))
    for k, shape in sizes.items():
        assert s.obs[k].shape == (B,) + tuple(shape), (name, k)
    assert sizes["ground_truth"] == (len(offers.ground_truth),)  # the declared layout names every component
    assert ("position" in sizes) == bool(offers.position)
    if offers.position:
        assert sizes["position"] == (len(offers.position),)
    zeros = jnp.zeros((B, vec.action_size))
    dones = []
    first = s
    for _ in range(3):
        s = step(s, zeros)
        dones.append(np.asarray(s.done).tolist())
    assert dones == [[0, 0], [0, 0], [1, 0]]  # horizons 3 and 5: agent 0 was reset inside the step
    # a step returns the reset's types (shapes, dtypes, weak types): the jitted step is not built again on its own
    # output (a weak-typed reward term once cost the cheetah a second compile of its step)
    types = lambda t: [(x.shape, x.dtype, jax.typeof(x).weak_type) for x in jax.tree.leaves(t)]  # noqa: E731
    assert jax.tree.structure(s) == jax.tree.structure(first) and types(s) == types(first), name
    assert set(envs_mjx.base.EnvInfo.__required_keys__) <= set(s.info)  # the typed info, after resets too
    assert set(s.info["last"]) == set(envs_mjx.base.EpisodeCounters.__required_keys__)
    assert int(s.info["last"]["steps"][0]) == 3 and int(s.info["steps"][0]) == 0
    assert float(s.info["last_obs"]["time"][0, 0]) == 3.0 and float(s.obs["time"][0, 0]) == 0.0


def test_declared_score_and_test_set(bare):
    name, vec, reset, *_ = bare
    offers = vec.offers
    sc = offers.score
    assert sc.name and sc.low < sc.high
    assert sc.normalise(sc.low) == 0.0 and sc.normalise(sc.high) == 1.0
    assert envs_mjx.offers(name).score == sc  # the registry's answer is the env's
    ts = offers.testset
    assert ts is not None and ts.mode in envs_mjx.base.MODES and ts.decisions > 0
    env = envs_mjx.make(name, mode=ts.mode, pixels=False)
    assert env.observation_size["ground_truth"] == vec.observation_size["ground_truth"]
    gt = np.asarray(reset(jax.random.PRNGKey(0)).obs["ground_truth"][0])  # a state of the layout (the compiled reset)
    for t in (0, 1, 7):
        a = np.asarray(env.offers.testset.controller(gt, t))
        assert a.shape == (env.action_size,) and a.dtype == np.float32
        envs_mjx.base.check_range(a)
    rs = offers.random_starts
    assert rs is None or (rs.mode in envs_mjx.base.MODES and all(isinstance(k, str) for k, _ in rs.options))
    if rs is not None:
        envs_mjx.make(name, mode=rs.mode, pixels=False, **dict(rs.options))  # the options are valid ones


def test_declared_bump_test_agrees_with_the_step(bare):
    name, vec, reset, step, bump = bare
    if bump is None:  # an env without walls declares none and has no 'bumped' counter
        assert "bumped" not in reset(jax.random.PRNGKey(0)).info
        return
    s = reset(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    seen = set()
    for t in range(12):
        a = jax.random.uniform(jax.random.fold_in(key, t), (B, vec.action_size), minval=-1, maxval=1)
        predicted = np.asarray(bump(s, a))
        assert predicted.shape == (B,)
        s2 = step(s, a)
        np.testing.assert_array_equal(predicted, np.asarray(s2.info["bumped"]) > 0)  # reverted exactly when declared
        xy_before = np.asarray(s.obs["ground_truth"])[:, :2]
        moved = np.any(np.asarray(s2.info["last_obs"]["ground_truth"])[:, :2] != xy_before, 1)
        fresh = np.asarray(s2.done) > 0
        assert not np.any(predicted & moved & ~fresh)
        seen |= set(predicted.tolist())
        s = s2
    assert seen == {False, True}, seen  # both cases were exercised from the start by the corridor's walls


def test_declared_exploration_map(bare):
    name, vec, reset, step, _ = bare
    ex = vec.offers.exploration
    if ex is None:
        return
    (x0, x1), (y0, y1) = ex.extent
    assert x0 < x1 and y0 < y1 and ex.walls
    for (xa, ya), (xb, yb) in ex.walls:  # every wall segment lies on the map
        assert all(x0 <= x <= x1 for x in (xa, xb)) and all(y0 <= y <= y1 for y in (ya, yb))
    s = step(reset(jax.random.PRNGKey(0)), jnp.zeros((B, vec.action_size)))
    stats = jax.jit(ex.stats)(s)
    assert stats["xy"].shape == (B, 2) and stats["end_reached"].shape == (B,)
    np.testing.assert_array_equal(np.asarray(stats["xy"]), np.asarray(s.info["last_obs"]["ground_truth"])[:, :2])


def test_pendulum_test_set_controller_reads_the_model():
    """The swing-up controller's pole constants come from the MJCF model, as the file gives them."""
    import mujoco

    from envs_mjx.pendulum import swingup_controller

    mj = envs_mjx.make("pendulum", pixels=False).mj_model
    ctl = swingup_controller(mj)
    gt = np.array([0.1, 0.2, 0.99, 0.141, 2.04], np.float32)  # near the top: the push is not saturated
    m, inertia, lc, g = 5.018592, 0.2665395 + 5.018592 * 0.3**2, 0.3, 9.8  # pendulum.xml, pole
    energy = 0.5 * inertia * gt[4] ** 2 + m * g * lc * (gt[2] - 1.0)
    want = -np.sign(gt[4] * gt[2]) * min(1.0, abs(2.0 - energy)) * np.sign(2.0 - energy) - 0.3 * gt[0] - 0.03 * gt[1]
    np.testing.assert_array_equal(ctl(gt, 3), np.clip(np.array([want], np.float32), -1, 1))
    heavier = mujoco.MjModel.from_xml_path(envs_mjx.base.asset_path("pendulum.xml"))
    heavier.body_mass[2] *= 3
    assert not np.array_equal(swingup_controller(heavier)(gt, 3), ctl(gt, 3))


def test_demo_writes_a_gif_and_the_initial_frame(tmp_path):
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "envs_mjx.demo", "--out", str(tmp_path), "--steps", "2",
                        "--num-envs", "1", "--envs", "maze"], capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-2000:]
    assert (tmp_path / "maze.gif").stat().st_size > 1000 and (tmp_path / "maze_init.png").stat().st_size > 100
    assert "wrote" in p.stdout and "warp" not in p.stdout
