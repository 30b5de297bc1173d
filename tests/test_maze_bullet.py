"""The PyBullet original of the TurtleBot maze (envs_bullet.maze) and its vectorised stepping (envs_bullet.vector).

What must hold: the first-person frames at the fixed start match the original's (rendered by the same pybullet
3.2.7, spec 1.3); the kinematics, bump test, end line, distractor and goal task are those of spec 1.1-1.8; bad
inputs fail loudly; VecMaze auto-resets with ``last_obs``, staggers the horizons (spec 3.1) and gives the same
numbers with worker processes as in-process.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import cv2  # noqa: F401  (pinned in the lock file: a missing one is an error, not a skip)
import imageio.v2 as imageio
import pybullet as p

from envs_bullet import maze, vector
from envs_bullet.maze import MazeEnv

REFERENCE = Path(__file__).resolve().parent / "data" / "reference"
HEADINGS = {"east": 0.0, "north": math.pi / 2, "south": 3 * math.pi / 2, "west": math.pi}
PM = maze.POS_MULTIPLIER


def _reference(name: str) -> np.ndarray:
    path = REFERENCE / name
    assert path.is_file(), f"reference frame {path} is missing (it must not be skipped)"
    return imageio.imread(path)[..., :3]


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return math.inf if mse == 0 else 10 * math.log10(255.0**2 / mse)


@pytest.fixture(scope="module")
def env():
    e = MazeEnv(mode="srl", seed=0)
    yield e
    e.close()


@pytest.fixture(scope="module")
def fast():
    e = MazeEnv(mode="srl", seed=0, render=False)
    yield e
    e.close()


# -------------------------------------------------------------------------------------------------------- frames
@pytest.mark.parametrize("name", list(HEADINGS))
def test_start_frames_match_the_original(env, name):
    ref = _reference(f"fpv_start_{name}.png")  # 64x64 frames upscaled 4x (nearest)
    assert ref.shape == (256, 256, 3)
    ref = ref[::4, ::4]
    obs = env.reset(heading=HEADINGS[name])
    ours = obs["pixels"].transpose(1, 2, 0)
    assert obs["pixels"].shape == (3, 64, 64) and obs["pixels"].dtype == np.uint8
    value = psnr(ours, ref)
    print(f"fpv_start_{name}: PSNR {value} dB, max abs diff {np.abs(ours.astype(int) - ref).max()}")
    assert value >= 40.0, f"{name}: PSNR {value:.1f} dB against the original's frame"


def test_south_is_minus_half_pi(env):
    a = env.reset(heading=3 * math.pi / 2)["pixels"]
    b = env.reset(heading=-math.pi / 2)["pixels"]
    assert psnr(a, b) >= 40.0


def test_map_view_matches_outside_the_robot(env):
    env.reset(heading=0.0)
    ref = _reference("map_view.png")
    ours = env.map_view(256)
    assert ours.shape == ref.shape
    diff = np.abs(ours.astype(int) - ref.astype(int)).max(-1) > 0
    ys, xs = np.nonzero(diff)
    # only the robot differs (the original's turtlebot against our cylinder): a patch of at most 24 x 24 px
    assert len(ys) == 0 or (np.ptp(ys) < 24 and np.ptp(xs) < 24), (ys.min(), ys.max(), xs.min(), xs.max())


def test_render_full_and_wall_mask(env):
    env.reset(heading=0.0)  # facing wall_bottomRight, 0.75 m away
    rgb, seg = env.render_full()
    assert rgb.shape == (96, 96, 3) and rgb.dtype == np.uint8 and seg.shape == (96, 96) and seg.dtype == np.int32
    mask = env.wall_mask(seg)
    assert mask.mean() > 0.5
    assert set(np.unique(seg[mask])) == {env.wall_ids[maze.DISTRACTOR_WALL]}
    assert set(np.unique(seg[~mask])) <= {env.floor_id, -1}
    assert env.robot_id not in seg  # never seen by its own camera
    r, g, b = rgb[mask].astype(float).mean(0)  # yellow, shaded by TinyRenderer's default light
    assert r > 150 and g > 120 and b < 60, (r, g, b)


# ---------------------------------------------------------------------------------------------------- kinematics
def test_kinematics_exact(fast):
    obs = fast.reset(heading=0.25)
    assert np.allclose(obs["ground_truth"], [5.25, 3.75, 0.25]) and obs["time"][0] == 0
    x, y = 5.25, 3.75
    for a in ([-1.0, 0.0], [-0.5, 0.25], [0.0, 0.0], [-1.0, -0.5]):
        obs, r, done, info = fast.step(np.array(a))
        x, y = x + a[0] * PM, y + a[1] * PM
        assert fast.position.tolist() == [x, y]  # float64, exactly the original's sums
        assert not info["bumped"] and r == 0.0 and not done
    assert np.allclose(obs["ground_truth"][:2], [x, y], atol=1e-6)
    assert obs["time"][0] == 4 and info["steps"] == 4
    # float32 actions: the displacement is computed in float32, as numpy does in the original
    before = fast.position
    a32 = np.array([-0.3, 0.1], np.float32)
    fast.step(a32)
    assert fast.position.tolist() == (before + a32 * np.float32(PM)).tolist()


def test_heading_rule(fast):
    fast.reset(heading=1.0)
    obs = fast.step([0.0, 0.0])[0]
    assert math.isclose(fast.theta, 1.0) and np.isclose(obs["ground_truth"][2], 1.0)  # zero action keeps it
    assert fast.position.tolist() == list(maze.START_XY)
    for a in ([0.0, 1.0], [-1.0, -1.0], [0.3, -0.2], [-1.0, 0.0]):
        obs = fast.step(a)[0]
        want = math.atan2(a[1], a[0])
        assert fast.theta == want
        assert np.isclose(obs["ground_truth"][2], want % (2 * math.pi), atol=1e-6)
        assert 0 <= obs["ground_truth"][2] < 2 * math.pi


def test_bump_reverts_position_keeps_heading(fast):
    fast.reset(heading=0.0)
    obs, r, _, info = fast.step([0.0, 1.0])  # y 3.75 -> 4.003125 (free up to 4.05)
    assert not info["bumped"] and fast.position[1] == 3.75 + PM and r == 0.0
    before = fast.position
    assert fast.bump([-0.3, 1.0]) and fast.position.tolist() == before.tolist()  # bump() moves nothing
    obs, r, _, info = fast.step([-0.3, 1.0])
    assert info["bumped"] and fast.position.tolist() == before.tolist()
    assert r == -1.0  # srl mode: the env's own -int(has_bumped) (spec 1.4)
    assert fast.theta == math.atan2(1.0, -0.3)
    assert np.isclose(obs["ground_truth"][2], math.atan2(1.0, -0.3))
    assert not fast.bump([-1.0, -0.1])
    assert fast.detect_collision(fast.position + np.array([-0.3, 1.0]) * PM)


# ----------------------------------------------------------------------------------------------------- bump test
def test_bump_boundaries():
    eps = 1e-9
    free = [(0.45, 3.75), (5.55, 3.75), (3.0, 0.45), (3.0, 4.05), (3.0, 1.05), (3.0, 3.45), (1.05, 2.25),
            (0.45, 2.25), (5.55, 0.75), (1.05, 0.45), (1.05, 4.05)]
    bumped = [(0.45 - eps, 3.75), (5.55 + eps, 3.75), (3.0, 0.45 - eps), (3.0, 4.05 + eps), (3.0, 1.05 + eps),
              (3.0, 3.45 - eps), (1.05 + eps, 2.25), (0.45 - eps, 2.25), (5.55 + eps, 0.75), (-1.0, -1.0),
              (3.0, 2.25), (7.0, 2.0)]
    for x, y in free:
        assert not maze.collides(x, y), (x, y)
    for x, y in bumped:
        assert maze.collides(x, y), (x, y)
    pts = np.array(free + bumped)
    want = [False] * len(free) + [True] * len(bumped)
    assert maze.collides(pts[:, 0], pts[:, 1]).tolist() == want
    assert maze.detect_collision(pts).tolist() == want
    assert maze.detect_collision(np.c_[pts, np.zeros(len(pts))]).tolist() == want  # (x, y, z) positions


def test_every_wall_bumps_and_free_region_is_consistent():
    rng = np.random.RandomState(0)
    for w in maze.WALLS:  # points on and next to every wall's centre line bump
        t = rng.uniform(-0.5, 0.5, 50) * w.length
        for off in (0.0, 0.44, -0.44):
            x = w.center[0] + t * math.cos(w.yaw) - off * math.sin(w.yaw)
            y = w.center[1] + t * math.sin(w.yaw) + off * math.cos(w.yaw)
            assert np.all(maze.collides(x, y)), (w.name, off)
    pts = rng.uniform([-0.5, -0.5], [6.5, 5.0], (20000, 2))
    inside = np.zeros(len(pts), bool)
    for x0, x1, y0, y1 in maze.FREE_REGION:
        inside |= (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
    assert np.array_equal(~inside, maze.collides(pts[:, 0], pts[:, 1]))


def test_end_line():
    assert maze.END_X == 5.23 and maze.END_Y == 1.04987811
    assert maze.end_reached(5.2301, 1.0) and maze.end_reached(5.55, 0.45)
    assert not maze.end_reached(5.23, 1.0) and not maze.end_reached(5.3, 1.04987811)
    assert not maze.end_reached(*maze.START_XY)
    assert maze.end_reached(np.array([5.3, 5.0]), np.array([0.5, 0.5])).tolist() == [True, False]


def test_end_reached_in_info(fast):
    fast.reset(pos=(5.0, 0.75), heading=0.0)
    _, _, _, info = fast.step([0.5, 0.0])  # x 5.1265625: not yet
    assert not info["end_reached"]
    _, _, _, info = fast.step([0.5, 0.0])  # x 5.253125 > 5.23
    assert info["end_reached"] and not info["bumped"]


# ---------------------------------------------------------------------------------------------------- distractor
def test_distractor_changes_only_that_wall():
    e = MazeEnv(seed=3, distractor=True)
    try:
        e.reset(heading=0.1)  # the distractor and wall_right/wall_inRight in view
        rgb0, seg0 = e.render_full()
        colours = set()
        for _ in range(3):
            e.step([0.0, 0.0])  # no move, heading kept: only the colour changes
            rgb, seg = e.render_full()
            assert np.array_equal(seg, seg0)
            changed = np.any(rgb != rgb0, -1)
            assert changed.any()
            assert np.all(seg[changed] == e.wall_ids[maze.DISTRACTOR_WALL])
            data = {w: e.client.getVisualShapeData(w)[0][7] for w in e.wall_ids}
            for i, w in enumerate(e.wall_ids):
                want = (list(e.distractor_rgb / 255.0) + [1.0]) if i == maze.DISTRACTOR_WALL else maze.WALLS[i].rgba
                assert np.allclose(data[w], want), maze.WALLS[i].name
            assert np.all((e.distractor_rgb >= 0) & (e.distractor_rgb <= 254))
            colours.add(tuple(e.distractor_rgb.tolist()))
        assert len(colours) == 3
        e.step([0.0, 0.0], distractor_rgb=(10, 20, 30))  # explicit colour (parity)
        assert np.allclose(e.client.getVisualShapeData(e.wall_ids[7])[0][7], [10 / 255, 20 / 255, 30 / 255, 1])
        e.reset(heading=0.1)  # reset does not re-colour it
        assert np.allclose(e.client.getVisualShapeData(e.wall_ids[7])[0][7], [10 / 255, 20 / 255, 30 / 255, 1])
    finally:
        e.close()


def test_distractor_rng_is_separate_and_reproducible():
    runs = []
    for distractor in (False, True, True):
        e = MazeEnv(seed=5, distractor=distractor, render=False)
        thetas, cols = [], []
        for _ in range(3):
            thetas.append(e.reset()["ground_truth"][2])
            e.step([0.1, 0.0])
            cols.append(None if e.distractor_rgb is None else tuple(e.distractor_rgb.tolist()))
        runs.append((thetas, cols))
        e.close()
    assert runs[0][0] == runs[1][0] == runs[2][0]  # colours do not shift the heading draws
    assert runs[1][1] == runs[2][1] and runs[0][1] == [None] * 3


def test_heading_random_at_reset():
    e = MazeEnv(seed=7, render=False)
    want = np.random.RandomState(7).uniform(0, 2 * np.pi, 5)[1:]  # the constructor's reset took the first draw
    got = [e.reset()["ground_truth"] for _ in range(4)]
    e.close()
    assert np.allclose([g[2] for g in got], want, atol=1e-6)
    assert all(np.allclose(g[:2], maze.START_XY) for g in got)  # srl: the fixed start


@pytest.mark.parametrize("seed", [2, 11])
def test_first_reset_heading_is_the_seed_streams_second_draw(seed):
    """spec 1.4: the original's constructor resets once, so the first heading a user observes is the second draw
    of ``RandomState(seed).uniform(0, 2 pi)`` (seed 2: 0.1629 rad, not 2.739)."""
    first, second = np.random.RandomState(seed).uniform(0, 2 * np.pi, 2)
    e = MazeEnv(seed=seed, render=False)
    assert e.theta == first and e.steps == 0  # the constructor's own reset
    obs = e.reset()
    e.close()
    assert e.theta == second and np.isclose(obs["ground_truth"][2], second, atol=1e-6)


def test_state_at_sets_the_pose_without_drawing(env):
    rng_before = env.get_state()["rng"]
    obs = env.state_at(5.25, 3.75, 0.0)
    assert env.get_state()["rng"] == rng_before  # no RNG draw
    assert np.allclose(obs["ground_truth"], [5.25, 3.75, 0.0]) and obs["time"][0] == 0 and env.steps == 0
    np.testing.assert_array_equal(obs["pixels"], env.reset(heading=0.0)["pixels"])
    obs = env.state_at(0.75, 2.0, -math.pi / 2)
    assert np.allclose(obs["ground_truth"], [0.75, 2.0, 1.5 * math.pi]) and env.position.tolist() == [0.75, 2.0]
    with pytest.raises(ValueError, match=r"fails the bump test.*U-shaped free region"):
        env.state_at(3.0, 2.25, 0.0)
    with pytest.raises(ValueError, match="heading must be a number"):
        env.state_at(5.25, 3.75, None)
    with pytest.raises(ValueError, match="goal is a task-mode option"):
        env.state_at(5.25, 3.75, 0.0, goal=(1.0, 1.0))
    e = MazeEnv(mode="task", seed=3, render=False)
    g = e.goal.copy()
    obs = e.state_at(3.0, 3.75, 1.0)
    assert np.allclose(obs["goal"], g) and e.position.tolist() == [3.0, 3.75]
    assert np.allclose(e.state_at(3.0, 3.75, 1.0, goal=(1.0, 0.75))["goal"], [1.0, 0.75])
    e.close()


# ---------------------------------------------------------------------------------------------------- task mode
def test_task_goal_zones_and_starts():
    e = MazeEnv(mode="task", seed=1, render=False)
    assert e.horizon == 100
    zones = []
    for _ in range(600):
        obs = e.reset()
        g, s = e.goal, e.position
        assert obs["goal"].dtype == np.float32 and np.allclose(obs["goal"], g)
        hit = [z for z, ((x0, x1), (y0, y1)) in maze.GOAL_ZONES.items() if x0 <= g[0] <= x1 and y0 <= g[1] <= y1]
        assert len(hit) == 1, g
        zones.append(hit[0])
        assert np.linalg.norm(s - g) >= 0.6 and not maze.collides(*s)
        assert any(x0 <= s[0] <= x1 and y0 <= s[1] <= y1 for (x0, x1), (y0, y1) in maze.GOAL_ZONES.values())
    e.close()
    freq = np.bincount(zones, minlength=4)[1:] / len(zones)
    assert np.all(np.abs(freq - 1 / 3) < 0.07), freq  # uniform over zones, not over area


def test_task_reward_and_horizon():
    e = MazeEnv(mode="task", seed=2, render=False, horizon=3)
    e.reset(pos=(3.0, 3.75), heading=0.0, goal=(3.0 + 2 * PM + 0.1, 3.75))
    _, r, done, info = e.step([1.0, 0.0])  # 0.353 m away
    assert r == -1.0 and info["is_success"] == 0.0 and not done
    _, r, done, info = e.step([1.0, 0.0])  # 0.1 m away
    assert r == 0.0 and info["is_success"] == 1.0 and not done
    _, r, done, info = e.step([0.0, 0.0])
    assert r == 0.0 and done  # no termination at the goal, only the horizon
    e.close()
    e = MazeEnv(mode="srl", seed=2, render=False)
    assert e.horizon == 500
    e.reset()
    _, r, _, info = e.step([1.0, 0.0])  # x 5.503 < 5.55: free
    assert r == 0.0 and not info["bumped"]
    _, r, _, info = e.step([1.0, 0.0])  # x 5.756 > 5.55: bumped, reverted
    assert r == -1.0 and info["bumped"]  # spec 1.4: -1 on a bump in the reward-free runs
    e.close()


# ---------------------------------------------------------------------------------------------------- bad inputs
def test_bad_inputs(fast):
    with pytest.raises(ValueError, match=r"unknown MazeEnv option.*'colour'.*valid options"):
        MazeEnv(colour=True)
    with pytest.raises(ValueError, match=r"unknown mode 'rl'.*'srl', 'task'"):
        MazeEnv(mode="rl")
    with pytest.raises(ValueError, match="horizon"):
        MazeEnv(horizon=0)
    fast.reset()
    with pytest.raises(ValueError, match=r"\[-1, 1\].*1\.5"):
        fast.step([1.5, 0.0])
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        fast.step([0.0, float("nan")])
    with pytest.raises(ValueError, match=r"shape \(3,\).*expected \(2,\)"):
        fast.step([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"shape \(1, 2\)"):
        fast.bump([[0.1, 0.2]])
    with pytest.raises(ValueError, match=r"start position \(3\.0, 2\.25\) fails the bump test.*U-shaped free region"):
        fast.reset(pos=(3.0, 2.25))
    with pytest.raises(ValueError, match=r"\(0\.2, 3\.75\)"):
        fast.reset(pos=(0.2, 3.75))
    with pytest.raises(ValueError, match="task-mode"):
        fast.reset(goal=(3.0, 3.75))
    with pytest.raises(ValueError, match="distractor=False"):
        fast.step([0.0, 0.0], distractor_rgb=(1, 2, 3))
    with pytest.raises(ValueError, match=r"unknown MazeEnv option.*'foo'"):
        vector.VecMaze(2, workers=0, foo=1)
    with pytest.raises(ValueError, match=r"shape \(2, 3\); expected \(2, 2\)"):
        with vector.VecMaze(2, workers=0, render=False) as v:
            v.reset()
            v.step(np.zeros((2, 3)))


# -------------------------------------------------------------------------------------------------------- VecMaze
def test_vecmaze_worker_errors_reach_the_caller():
    with pytest.raises(ValueError, match=r"image_size must be an int in \[8, 1024\]; got 3"):
        vector.VecMaze(2, workers=1, image_size=3)
    with vector.VecMaze(2, workers=1, render=False, distractor=True) as v:
        v.reset()
        with pytest.raises(ValueError, match=r"\[0, 255\]"):
            v.step(np.zeros((2, 2)), distractor_rgb=[[0, 0, 0], [0, 0, 300]])
        with pytest.raises(ValueError, match="'no_such_method' is not a public MazeEnv method"):
            v.call("no_such_method")
        with pytest.raises(ValueError, match=r"start position \(3\.0, 2\.25\)"):  # raised in the worker
            v.call("reset", (3.0, 2.25))
        assert v.step(np.zeros((2, 2)))[0]["time"][:, 0].tolist() == [1, 1]  # the worker still serves


def test_staggered_horizons():
    assert vector.horizons(32).tolist() == list(range(500, 532))
    assert vector.horizons(32, horizon=469).tolist() == list(range(469, 501))  # evalExplor
    assert vector.horizons(4, "task").tolist() == [100] * 4


def test_vecmaze_auto_reset_last_obs_and_seeds():
    with vector.VecMaze(3, seed=10, workers=0, render=False, horizon=4) as v:
        assert v.horizons.tolist() == [4, 19, 35]
        obs = v.reset()
        assert obs["ground_truth"].shape == (3, 3) and obs["pixels"].shape == (3, 3, 64, 64)
        for i in range(3):  # agent i seeded seed + i + 1
            want = np.random.RandomState(10 + i + 1).uniform(0, 2 * np.pi, 2)[1]  # 2nd draw (spec 1.4)
            assert np.isclose(obs["ground_truth"][i, 2], want)
        a = np.tile(np.array([[-1.0, 0.0]], np.float32), (3, 1))
        for t in range(4):
            assert v.bumps(a).tolist() == [False] * 3
            obs, r, done, info = v.step(a)
        assert done.tolist() == [True, False, False] and r.dtype == np.float32
        x = np.float64(5.25)
        for _ in range(4):
            x = x + np.float32(-1.0) * np.float32(PM)
        assert np.allclose(info["last_obs"]["ground_truth"][:, 0], x)  # o_{t+1} before the reset
        assert info["last_obs"]["time"][:, 0].tolist() == [4, 4, 4]
        assert np.allclose(obs["ground_truth"][0, :2], maze.START_XY) and obs["time"][0, 0] == 0
        assert np.allclose(obs["ground_truth"][1:, 0], x) and obs["time"][1:, 0].tolist() == [4, 4]
        assert np.allclose(v.positions(), obs["ground_truth"])
        assert v.positions().dtype == np.float32


def test_vecmaze_workers_match_in_process():
    kw = dict(seed=4, distractor=True, horizon=3)
    rng = np.random.RandomState(0)
    actions = rng.uniform(-1, 1, (5, 3, 2)).astype(np.float32)
    out = {}
    for workers in (0, 2):
        with vector.VecMaze(3, workers=workers, **kw) as v:
            seq = [v.reset()]
            for a in actions:
                seq.append((v.bumps(a), *v.step(a)))
            seq.append(v.call("render_full"))
            out[workers] = seq
    a, b = out[0], out[2]
    for k in a[0]:
        assert np.array_equal(a[0][k], b[0][k]), k
    for sa, sb in zip(a[1:-1], b[1:-1]):
        bumps_a, obs_a, r_a, d_a, info_a = sa
        bumps_b, obs_b, r_b, d_b, info_b = sb
        assert np.array_equal(bumps_a, bumps_b) and np.array_equal(r_a, r_b) and np.array_equal(d_a, d_b)
        assert np.array_equal(bumps_a, info_a["bumped"])
        for k in obs_a:
            assert np.array_equal(obs_a[k], obs_b[k]), k
            assert np.array_equal(info_a["last_obs"][k], info_b["last_obs"][k]), k
    for (rgb_a, seg_a), (rgb_b, seg_b) in zip(a[-1], b[-1]):
        assert np.array_equal(rgb_a, rgb_b) and np.array_equal(seg_a, seg_b)
    assert any(s[3].any() for s in a[1:-1])  # an auto reset happened


def test_ground_truth_yaw_is_pybullets(fast):
    obs = fast.reset(heading=2.0)
    orn = fast.client.getBasePositionAndOrientation(fast.robot_id)[1]
    assert np.isclose(obs["ground_truth"][2], p.getEulerFromQuaternion(orn)[2] % (2 * np.pi))


def test_env_state_round_trip_continues_identically():
    """get_state/set_state (checkpoints of maze_bullet runs): a restored env continues as the original does."""
    a = MazeEnv(seed=4, distractor=True)
    a.reset()
    for act in ([0.5, -0.2], [1.0, 1.0], [0.0, 0.0]):
        a.step(np.array(act, np.float32))
    state = a.get_state()
    b = MazeEnv(seed=99, distractor=True)
    b.reset()
    obs_b = b.set_state(state)
    np.testing.assert_array_equal(obs_b["pixels"], a.frame().transpose(2, 0, 1))
    for act in ([-1.0, 0.3], [0.2, 0.9]):
        oa, *_ = a.step(np.array(act, np.float32))
        ob, *_ = b.step(np.array(act, np.float32))
        np.testing.assert_array_equal(oa["pixels"], ob["pixels"])
        np.testing.assert_array_equal(oa["ground_truth"], ob["ground_truth"])
    a.close()
    b.close()
